# TLS: the link is encrypted and workers/CLIs verify that they talk to the real coordinator
# (its certificate, signed by the farm CA, names coord.lan). Clients are not authenticated:
# combine with mtls/ or userpass-tls/ for that.
transport:
  mode: router
  listen: [tls/0.0.0.0:7447]
security:
  tls:
    root_ca: /etc/bofarm/pki/ca.pem
    cert: /etc/bofarm/pki/coordinator.pem
    key: /etc/bofarm/pki/coordinator.key
