# A thin mirror of deploy/install-deps.sh and the README's build commands (no registry is reachable from the
# build machines, so this file is kept right by construction rather than by building it there).
#
# The runtime image serves stations on the network, so it runs with TLS, mutual TLS and tokens (issue 12):
# astrocal-server starts with deploy/astrocal-server.json, which takes everything secret from one mounted folder,
# /etc/astrocal/secrets (mount it read-only; the server runs as uid/gid 10001, which must be able to read it):
#   server.pem        the server's certificate (chain), naming the host stations connect to, and localhost
#   server.key        its private key                                                   (tls.cert, tls.key)
#   client-ca.pem     the CA whose client certificates the server accepts (mutual TLS)  (tls.client_ca)
#   tokens.json       {"tokens": [{"name", "role", "sha256"}, …]} (deploy/make-token.sh) (auth.tokens_file)
#   ca.pem            the CA that signed server.pem           } for the health check below, which calls
#   healthcheck.pem   a client certificate from client-ca.pem } https://localhost:8080/healthz as a client
#   healthcheck.key   its key                                 } would (no token: /healthz is open)
# The database lives in the volume /var/lib/astrocal (owned by 10001). Tokens are reloaded on SIGHUP
# (docker kill --signal HUP CONTAINER) after tokens.json changed. For a trial, deploy/make-test-ca.sh DIR makes
# a CA and certificates for localhost: ca.pem serves as ca.pem and client-ca.pem, client.pem/client.key as
# healthcheck.pem/healthcheck.key (and as a station's --cert/--key).
#   docker run -d -p 50051:50051 -p 8080:8080 -v "$PWD/secrets:/etc/astrocal/secrets:ro" \
#     -v astrocal-db:/var/lib/astrocal IMAGE
FROM debian:12 AS build
WORKDIR /src
COPY deploy/install-deps.sh deploy/install-deps.sh
RUN deploy/install-deps.sh
COPY . .
# .dockerignore leaves .git out: the commit comes in as a build argument (docker build --build-arg
# ASTROCAL_BUILD_COMMIT=$(git rev-parse --short=12 HEAD) .), for --version and the stored estimator_version.
ARG ASTROCAL_BUILD_COMMIT=unknown
ENV ASTROCAL_BUILD_COMMIT=${ASTROCAL_BUILD_COMMIT}
RUN deploy/build.sh release && ASTROCAL_SKIP_ASAN=1 ASTROCAL_SKIP_FUZZ=1 deploy/test.sh

FROM debian:12 AS runtime
COPY deploy/install-deps.sh /usr/local/share/astrocal/install-deps.sh
RUN /usr/local/share/astrocal/install-deps.sh --runtime-only && rm -rf /var/lib/apt/lists/*
# A fixed, unprivileged user (no login, no home but the database folder): the server needs no privilege.
RUN groupadd --system --gid 10001 astrocal \
    && useradd --system --uid 10001 --gid astrocal --home-dir /var/lib/astrocal --no-create-home \
       --shell /usr/sbin/nologin astrocal \
    && install -d -o astrocal -g astrocal -m 0750 /var/lib/astrocal \
    && install -d -m 0755 /etc/astrocal/secrets
COPY --from=build /src/build/release/client/astrocal /usr/local/bin/astrocal
COPY --from=build /src/build/release/server/astrocal-server /usr/local/bin/astrocal-server
COPY deploy/astrocal-server.json /etc/astrocal-server.json
COPY deploy/make-token.sh /usr/local/share/astrocal/make-token.sh
COPY deploy/cluster/node-entry.sh /usr/local/bin/astrocal-node-entry
USER 10001:10001
VOLUME /var/lib/astrocal
EXPOSE 50051 8080
# Healthy while GET /healthz answers 200 over the same TLS as the stations' (503 while the database cannot be
# written or the server is starting); the server's certificate is verified with ca.pem, so an expired or
# replaced certificate shows here too.
HEALTHCHECK --interval=30s --timeout=10s --start-period=60s --retries=3 \
  CMD ["curl", "--silent", "--show-error", "--fail", "--output", "/dev/null", "--max-time", "5", \
       "--resolve", "localhost:8080:127.0.0.1", "--cacert", "/etc/astrocal/secrets/ca.pem", \
       "--cert", "/etc/astrocal/secrets/healthcheck.pem", "--key", "/etc/astrocal/secrets/healthcheck.key", \
       "https://localhost:8080/healthz"]
ENTRYPOINT ["astrocal-server", "--config", "/etc/astrocal-server.json", "--db", "/var/lib/astrocal/astrocal.db", \
            "--grpc-listen", "0.0.0.0:50051", "--http-listen", "0.0.0.0:8080"]
