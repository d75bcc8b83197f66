# Three astrocal-server nodes on one PostgreSQL (issue 15, part 6). A station names all three by the ports this
# file publishes on the compose host HOST (`astrocal stream --server HOST:50051,HOST:50052,HOST:50053`, or
# station.py --server …; inside the compose network each node is nodeN:50051) and goes on through another when
# its node dies: that node takes the session over from the stored packets (README, "Several nodes"). In production the database is the site's own replicated PostgreSQL (point ASTROCAL_DB at
# it and drop the `postgres` service); this file's `postgres` is for a trial.
#
#   cd deploy/cluster
#   cp -r ../../secrets ./secrets     # server.pem, server.key, client-ca.pem, tokens.json, … (see Dockerfile)
#   printf '%s' "$PASSWORD" > secrets/pg_password
#   printf 'postgres:5432:astrocal:astrocal:%s\n' "$PASSWORD" > secrets/pgpass
#   chmod 0600 secrets/pg_password secrets/pgpass
#   docker compose up -d
# The nodes start as root only for their entry point (deploy/cluster/node-entry.sh), which copies the mounted
# pgpass to /run/astrocal/pgpass owned by the server's uid 10001 with mode 0600 — the only form libpq reads
# (compose outside swarm ignores a secret's uid and mode) — and then runs the server as uid 10001.
#
# Sizing (docs/PERFORMANCE.md, measured on one 2-core machine holding node, database and load): a node on
# PostgreSQL takes about 64 stations at 200 Hz with p99 acknowledgement ≤ 20 ms and about 600 packets of 2000
# samples a second flat out; an open session costs about 0.4 MiB in its first minute and 2–3 MiB when whole.
# Run N + 1 nodes for N nodes' worth of stations, so that the loss of one leaves enough; keep
# limits.max_open_sessions of each node above the stations it may have to take over, the PostgreSQL
# connections (db_connections, 4 per node, plus 1 for its lease) below the database's max_connections, and give
# the database cores of its own: it, not the nodes, bounds a large line.
name: astrocal
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: astrocal
      POSTGRES_PASSWORD_FILE: /run/secrets/pg_password
      POSTGRES_DB: astrocal
    secrets: [pg_password]
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "astrocal", "-d", "astrocal"]
      interval: 5s
      retries: 10

  node1: &node
    build: {context: ../.., dockerfile: Dockerfile}
    depends_on: {postgres: {condition: service_healthy}}
    # The server's command line with the database URL instead of its SQLite path (libpq reads the password
    # from the passfile; it is never in the URL, the logs or the process list), behind the node's entry point.
    user: "0:0"
    entrypoint: ["astrocal-node-entry", "astrocal-server", "--config", "/etc/astrocal-server.json",
                 "--db", "postgresql://astrocal@postgres:5432/astrocal?passfile=/run/astrocal/pgpass",
                 "--grpc-listen", "0.0.0.0:50051", "--http-listen", "0.0.0.0:8080"]
    secrets: [pgpass]
    volumes: ["./secrets:/etc/astrocal/secrets:ro"]
    ports: ["50051:50051", "8081:8080"]
    restart: on-failure
  node2:
    <<: *node
    ports: ["50052:50051", "8082:8080"]
  node3:
    <<: *node
    ports: ["50053:50051", "8083:8080"]

secrets:
  pg_password: {file: ./secrets/pg_password}   # the password alone
  pgpass: {file: ./secrets/pgpass}             # postgres:5432:astrocal:astrocal:PASSWORD (libpq's passfile)

volumes:
  pgdata:
