# Multi-machine deployment sketch (DESIGN.md §10): a pgvector-enabled Postgres, a zenoh router, the service.
# Several service replicas may point at the same database: matching of one map is serialised by a row lock.
# Not runnable on the development machines (no Docker engine there), so it is untested here.
# Set REACT_DB_PASSWORD (in the environment or a .env file beside this file): compose refuses to start without it.
# The admin token: docker compose exec service cat /app/var/admin.token
#
# Zenoh requires a login (docs/wire.md, "Who may join the zenoh network"): the router admits only the users of
# deploy/zenoh-users.txt (copy deploy/zenoh-users.example.txt, set real passwords), so a peer without
# credentials receives no map data. Give the service's and the robot's passwords in the environment:
#   REACT_ZENOH_SERVICE_PASSWORD=... REACT_ZENOH_ROBOT_PASSWORD=... docker compose up
services:
  db:
    image: pgvector/pgvector:pg17
    restart: unless-stopped
    environment:
      POSTGRES_USER: react
      POSTGRES_PASSWORD: ${REACT_DB_PASSWORD:?set REACT_DB_PASSWORD}
      POSTGRES_DB: react_sg
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U react -d react_sg"]
      interval: 5s
      timeout: 3s
      retries: 20

  zenoh:
    image: eclipse/zenoh:1.10.2   # keep in step with eclipse-zenoh in requirements.lock
    restart: unless-stopped
    # The REST plugin on the router's own loopback serves only the health check: it answers once zenohd runs.
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "127.0.0.1:8000"]
    volumes:
      - ./deploy/zenoh-router.json5:/etc/zenoh/router.json5:ro
      - ./deploy/zenoh-users.txt:/etc/zenoh/users.txt:ro
    ports:
      - "7447:7447"
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null http://127.0.0.1:8000/@/local/router || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 20

  service:
    build: .
    restart: unless-stopped
    depends_on:
      db:
        condition: service_healthy
      zenoh:
        condition: service_healthy
    environment:
      REACT_DATABASE__URL: postgresql://react:${REACT_DB_PASSWORD:?set REACT_DB_PASSWORD}@db:5432/react_sg
      REACT_STATE_DIR: /app/var
      REACT_ZENOH__MODE: client
      REACT_ZENOH__LISTEN: "[]"
      REACT_ZENOH__CONNECT: '["tcp/zenoh:7447"]'
      REACT_ZENOH__USER: service
      REACT_ZENOH__PASSWORD: ${REACT_ZENOH_SERVICE_PASSWORD:?set the service's zenoh password (deploy/zenoh-users.txt)}
    volumes:
      - state:/app/var          # admin.token and trained models
    ports:
      - "8000:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health')"]
      interval: 10s
      timeout: 5s
      retries: 10

  # A simulated robot streaming the Flat replica through the router, as a real robot would.
  # Give it a robot key: docker compose exec service react-sg keys create --role robot --robot sim_robot --name sim
  robot:
    build: .
    profiles: ["demo"]
    depends_on:
      service:
        condition: service_healthy
    environment:
      REACT_TOKEN: ${REACT_ROBOT_TOKEN:-}
      REACT_ZENOH_USER: sim_robot
      REACT_ZENOH_PASSWORD: ${REACT_ZENOH_ROBOT_PASSWORD:-}
    command: ["react-sg", "simulate", "flat", "--sessions", "2", "--out", "/tmp/sim", "--stream",
              "--connect", "tcp/zenoh:7447"]

volumes:
  pgdata:
  state:
