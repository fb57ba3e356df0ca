# User/password over TLS: TLS encrypts and proves the coordinator's identity; the password file
# admits only listed users, and access control gives each its role. (User/password without TLS
# is refused: it does not encrypt.)
transport:
  mode: router
  listen: [tls/0.0.0.0:7447]
security:
  tls:
    root_ca: /etc/bofarm/pki/ca.pem
    cert: /etc/bofarm/pki/coordinator.pem
    key: /etc/bofarm/pki/coordinator.key
  auth:
    dictionary_file: /etc/bofarm/users.txt   # see users.txt.example; mode 0640 root:bofarm
  # access control by user name (on: without it every listed user could also forge results or
  # serve other workers' jobs; docs/security.md "Threat model")
  access_control:
    identify_by: username
    workers: [w1, w2]        # users worker.w1, worker.w2
    operators: [alice]       # user operator.alice
