# Three astrocal-server nodes on one PostgreSQL (issue 15, part 6). A station names all three
# (`astrocal stream --server node1:50051,node2:50052,node3:50053`, or station.py --server …) and goes on
# through another when its node dies: that node takes the session over from the stored packets (README,
# "Several nodes"). In production the database is the site's own replicated PostgreSQL (point ASTROCAL_DB at
# it and drop the `postgres` service); this file's `postgres` is for a trial.
#
#   cd deploy/cluster
#   cp -r ../../secrets ./secrets     # server.pem, server.key, client-ca.pem, tokens.json, … (see Dockerfile)
#   printf '%s' "$PASSWORD" > secrets/pg_password
#   printf 'postgres:5432:astrocal:astrocal:%s\n' "$PASSWORD" > secrets/pgpass
#   docker compose up -d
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
    # The image's entry point, with the database URL instead of its SQLite path (libpq reads the password from
    # the passfile; it is never in the URL, the logs or the process list).
    entrypoint: ["astrocal-server", "--config", "/etc/astrocal-server.json",
                 "--db", "postgresql://astrocal@postgres:5432/astrocal?passfile=/run/secrets/pgpass",
                 "--grpc-listen", "0.0.0.0:50051", "--http-listen", "0.0.0.0:8080"]
    secrets:
      - source: pgpass
        mode: 0400
        uid: "10001"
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
