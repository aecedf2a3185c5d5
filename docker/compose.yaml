# nginx + three meshikd replicas sharing one store (docker compose v2):
#
#   docker compose -f docker/compose.yaml up --build
#   curl http://localhost:8080/healthz
#
# Untested by CI (no Docker engine runs there); the same topology, with
# the same nginx configuration rendered by the same script, runs as plain
# processes in tests/integration/test_scaleout.py.
#
# - r1, r2, r3: meshikd with --replica NAME (X-Meshik-Replica, metrics,
#   WebSocket welcome), --trust-proxy (the client address from nginx's
#   X-Forwarded-For) and --data-dir /data on one shared volume: a replica
#   that gets a session it does not hold loads it from there.
# - nginx: consistent hash on the session id from the path
#   (docker/nginx.conf.template); client_max_body_size = --max-body-mb.
#   Keep the --max-body-mb values here equal (the scale-out test checks).
# - nginx resolves r1..r3 once at start: after recreating a replica
#   container, restart nginx too (`docker compose restart nginx`).

x-meshikd: &meshikd
  build:
    context: ..
    dockerfile: docker/Dockerfile
    target: meshikd
  image: meshik/meshikd
  volumes:
    - meshik-data:/data
  restart: unless-stopped
  stop_grace_period: 15s

services:
  r1:
    <<: *meshikd
    command: ["--data-dir", "/data", "--replica", "r1", "--trust-proxy", "--max-body-mb", "64"]
  r2:
    <<: *meshikd
    command: ["--data-dir", "/data", "--replica", "r2", "--trust-proxy", "--max-body-mb", "64"]
  r3:
    <<: *meshikd
    command: ["--data-dir", "/data", "--replica", "r3", "--trust-proxy", "--max-body-mb", "64"]

  nginx:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: lb
    image: meshik/lb
    # the arguments of docker/nginx-conf.sh (the image's entrypoint renders
    # docker/nginx.conf.template with them, then runs nginx in the foreground)
    command: ["--listen", "8080", "--max-body-mb", "64", "--user", "www-data",
              "r1:8080", "r2:8080", "r3:8080"]
    # TLS (https://, wss://) ends here, not in meshikd (README "TLS"): put
    # the certificate chain and key in docker/tls/ and add before "r1:8080"
    #   "--tls-listen", "8443", "--tls-cert", "/etc/meshik/tls/fullchain.pem",
    #   "--tls-key", "/etc/meshik/tls/privkey.pem",
    # plus   volumes: ["./tls:/etc/meshik/tls:ro"]   and the port "8443:8443".
    ports:
      - "8080:8080"
    depends_on:
      r1: {condition: service_healthy}
      r2: {condition: service_healthy}
      r3: {condition: service_healthy}
    restart: unless-stopped

volumes:
  meshik-data: {}
