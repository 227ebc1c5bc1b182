# The cell on one host, one container per process, as on separate machines: a zenoh
# router with access control, and the sim, the estimator, the vision stub and the
# supervisor as its clients, each logged in with credentials of its own.
#
#   docker compose -f docker/compose.yaml up --abort-on-container-exit --exit-code-from supervisor
#
# The supervisor runs the scene's route and exits (0: every fixture fixed); the flags
# above then stop the rest. Nothing is published on the host: the containers share a
# private, internal network (no route out either), and the router listens on it alone.
# No container runs as root (the image's USER), none may gain privileges.
# docs/deployment.md: the same on several hosts.

x-clipfix: &clipfix
  build: { context: .., dockerfile: docker/Dockerfile }
  image: clipfix:latest
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  restart: "no"

x-client: &client
  <<: *clipfix
  networks: [cell]
  depends_on:
    router: { condition: service_started }

services:
  # Fresh passwords for every `up`: the router's user:password dictionary and one
  # credentials file per process, each into its own volume, so that each container
  # mounts its own alone.
  credentials:
    <<: *clipfix
    command: ["clipfix-router", "credentials", "/run/clipfix", "--replace",
              "--identity", "sim", "--identity", "estimator", "--identity", "supervisor",
              "--identity", "vision"]
    network_mode: none
    volumes:
      - router-credentials:/run/clipfix/router
      - sim-credentials:/run/clipfix/sim
      - estimator-credentials:/run/clipfix/estimator
      - supervisor-credentials:/run/clipfix/supervisor
      - vision-credentials:/run/clipfix/vision

  router:
    <<: *clipfix
    # 0.0.0.0 inside its container: the compose network's interface alone (no port is published)
    command: ["clipfix-router", "run", "--listen", "tcp/0.0.0.0:7447", "--cell", "cell0",
              "--users", "/run/clipfix/router/users"]
    volumes: ["router-credentials:/run/clipfix/router:ro"]
    networks: [cell]
    depends_on:
      credentials: { condition: service_completed_successfully }

  sim:
    <<: *client
    command: ["clipfix-sim", "--mode", "client", "--connect", "tcp/router:7447",
              "--credentials", "/run/clipfix/sim/credentials.json", "--cell", "cell0"]
    volumes: ["sim-credentials:/run/clipfix/sim:ro"]

  estimator:
    <<: *client
    command: ["clipfix-estimator", "--mode", "client", "--connect", "tcp/router:7447",
              "--credentials", "/run/clipfix/estimator/credentials.json", "--cell", "cell0"]
    volumes: ["estimator-credentials:/run/clipfix/estimator:ro"]

  vision:
    <<: *client
    command: ["clipfix-vision", "--mode", "client", "--connect", "tcp/router:7447",
              "--credentials", "/run/clipfix/vision/credentials.json", "--cell", "cell0"]
    volumes: ["vision-credentials:/run/clipfix/vision:ro"]

  supervisor:
    <<: *client
    # waits for the sim's, the estimator's and the vision stub's liveliness, then runs the route
    command: ["clipfix-supervisor", "run", "--mode", "client", "--connect", "tcp/router:7447",
              "--credentials", "/run/clipfix/supervisor/credentials.json", "--cell", "cell0"]
    volumes: ["supervisor-credentials:/run/clipfix/supervisor:ro"]

networks:
  cell:
    driver: bridge
    internal: true

volumes:
  router-credentials:
  sim-credentials:
  estimator-credentials:
  supervisor-credentials:
  vision-credentials:
