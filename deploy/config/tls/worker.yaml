transport:
  mode: client
  connect: [tls/coord.lan:7447]   # a name (or IP) in the coordinator's certificate
security:
  tls:
    root_ca: /etc/bofarm/pki/ca.pem
    verify_server_name: true
