# one file per worker: /etc/bofarm/security/worker-w1.yaml (bofarm-worker@w1 reads it)
transport:
  mode: client
  connect: [tls/coord.lan:7447]
security:
  tls:
    root_ca: /etc/bofarm/pki/ca.pem
    cert: /etc/bofarm/pki/worker.w1.pem
    key: /etc/bofarm/pki/worker.w1.key
    mtls: true
