transport:
  mode: client
  connect: [tcp/coord.lan:7447]
security: {}
