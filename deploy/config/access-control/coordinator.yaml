# Mutual TLS + access control (issue 8): workers may only answer on their own job keys, announce
# liveliness and fetch assets; only operators may submit, cancel or query. Identities are the
# certificates' common names (worker.w1, operator.alice). Denied traffic is dropped silently;
# the CLI explains a missing reply (docs/security.md).
transport:
  mode: router
  listen: [tls/0.0.0.0:7447]
security:
  tls:
    root_ca: /etc/bofarm/pki/ca.pem
    cert: /etc/bofarm/pki/coordinator.pem
    key: /etc/bofarm/pki/coordinator.key
    mtls: true
  access_control:
    identify_by: cert_common_name
    workers: [w1, w2]
    operators: [alice]
