# the CLI of operator alice (farm submit/status/cancel/list/query)
transport:
  mode: client
  connect: [tls/coord.lan:7447]
security:
  tls:
    root_ca: /etc/bofarm/pki/ca.pem
    cert: /etc/bofarm/pki/operator.alice.pem
    key: /etc/bofarm/pki/operator.alice.key
    mtls: true
