# A thin mirror of deploy/install-deps.sh and the README's build commands (no registry is reachable from the
# build machines, so this file is kept right by construction rather than by building it there).
FROM debian:12 AS build
WORKDIR /src
COPY deploy/install-deps.sh deploy/install-deps.sh
RUN deploy/install-deps.sh
COPY . .
RUN deploy/build.sh release && ASTROCAL_SKIP_ASAN=1 deploy/test.sh

FROM debian:12 AS runtime
COPY deploy/install-deps.sh /usr/local/share/astrocal/install-deps.sh
RUN /usr/local/share/astrocal/install-deps.sh --runtime-only && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/build/release/client/astrocal /usr/local/bin/astrocal
COPY --from=build /src/build/release/server/astrocal-server /usr/local/bin/astrocal-server
COPY deploy/astrocal-server.json /etc/astrocal-server.json
VOLUME /var/lib/astrocal
EXPOSE 50051 8080
ENTRYPOINT ["astrocal-server", "--config", "/etc/astrocal-server.json", "--db", "/var/lib/astrocal/astrocal.db", \
            "--grpc-listen", "0.0.0.0:50051", "--http-listen", "0.0.0.0:8080"]
