# Plain LAN: no encryption, no authentication. Only on a network you fully trust (a lab switch
# with nothing else on it). Anyone who can reach port 7447 can submit, read results, forge results
# and serve jobs. `farm coordinator` refuses to listen beyond loopback like this unless it is given
# --insecure (add it to BOFARM_COORDINATOR_ARGS); it then warns on every start.
transport:
  mode: router
  listen: [tcp/0.0.0.0:7447]
security: {}
