transport:
  mode: client
  connect: [tls/coord.lan:7447]
security:
  tls:
    root_ca: /etc/bofarm/pki/ca.pem
  auth:
    user: worker.w1
    password_file: /etc/bofarm/password   # first line is the password; mode 0600 bofarm
