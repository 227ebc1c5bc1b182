# One container per process on a shared network namespace, like the launch
# script on one machine. The sim listens; the others connect to it.
#   docker compose -f docker/compose.yaml up
services:
  sim:
    build: { context: .., dockerfile: docker/Dockerfile }
    command: ["clipfix-sim", "--listen", "tcp/0.0.0.0:7447", "--cell", "cell0", "--start-fixture", "P4"]
    network_mode: host
  demo:
    build: { context: .., dockerfile: docker/Dockerfile }
    command: ["clipfix-demo", "--connect", "tcp/127.0.0.1:7447", "--cell", "cell0"]
    network_mode: host
    depends_on: [sim]
