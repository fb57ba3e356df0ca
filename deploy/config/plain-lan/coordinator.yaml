# Plain LAN: no encryption, no authentication. Only on a network you fully trust (a lab switch
# with nothing else on it). Anyone who can reach port 7447 can submit, read results and serve jobs.
transport:
  mode: router
  listen: [tcp/0.0.0.0:7447]
security: {}
