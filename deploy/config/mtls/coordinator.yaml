# Mutual TLS: every worker and operator presents its own certificate signed by the farm CA
# (`farm certs create ... --workers w1,w2 --operators alice`); anything else cannot connect.
transport:
  mode: router
  listen: [tls/0.0.0.0:7447]
security:
  tls:
    root_ca: /etc/bofarm/pki/ca.pem
    cert: /etc/bofarm/pki/coordinator.pem
    key: /etc/bofarm/pki/coordinator.key
    mtls: true
