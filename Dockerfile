# rigloc images. deploy/podman.sh builds both from a clean clone (and makes the Debian base
# images locally when no registry is reachable):
#   podman build --format docker -t rigloc:dev .                     the server (default target)
#   podman build --format docker --target tools -t rigloc-tools:dev .  rigloc-client and rigloc
# (--format docker: the OCI format has no HEALTHCHECK; podman drops it there. docker build works
# too.) Run the server:
#   podman run -p 50051:50051 -v /maps:/maps:ro -v /etc/rigloc:/etc/rigloc:ro rigloc:dev \
#     --map /maps/city.rlm --tls-cert /etc/rigloc/tls.crt --tls-key /etc/rigloc/tls.key \
#     --tokens /etc/rigloc/tokens --metrics-listen 0.0.0.0:9464
# The entrypoint listens on 0.0.0.0:50051 and serves health alone, plaintext, on 0.0.0.0:50052
# (--health-listen, for probes: they speak neither TLS nor tokens); both can be overridden by
# giving the flag again. The HEALTHCHECK asks the address the server wrote to its --health-file,
# so it follows either. All dependencies are Debian 12 packages; nothing is downloaded besides apt.
FROM debian:12 AS build
WORKDIR /src
COPY scripts/install_deps.sh scripts/install_deps.sh
RUN ./scripts/install_deps.sh --no-colmap && apt-get clean && rm -rf /var/lib/apt/lists/*
COPY . .
RUN cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DRIGLOC_BUILD_TESTS=OFF -DRIGLOC_BUILD_BENCH=OFF \
 && cmake --build build -j"$(nproc)" --target rigloc-server rigloc-health rigloc-client rigloc \
 && mkdir /out \
 && ./scripts/runtime_packages.sh build/server/rigloc-server build/server/rigloc-health > /out/server.packages \
 && ./scripts/runtime_packages.sh build/client/rigloc-client build/tools/rigloc/rigloc > /out/tools.packages \
 && strip -o /out/rigloc-server build/server/rigloc-server \
 && strip -o /out/rigloc-health build/server/rigloc-health \
 && strip -o /out/rigloc-client build/client/rigloc-client \
 && strip -o /out/rigloc build/tools/rigloc/rigloc

# rigloc-client and the rigloc tool (maps, tokens, evaluation): they need OpenCV's image and
# feature libraries, which the server does not load.
FROM debian:12-slim AS tools
COPY --from=build /out/tools.packages /src/scripts/install_runtime.sh /usr/local/share/rigloc/
RUN /usr/local/share/rigloc/install_runtime.sh /usr/local/share/rigloc/tools.packages
COPY --from=build /out/rigloc-client /out/rigloc /usr/local/bin/
USER 10001:10001
ENTRYPOINT ["rigloc-client"]

# The server: only the libraries rigloc-server and rigloc-health load (scripts/runtime_packages.sh).
FROM debian:12-slim AS server
COPY --from=build /out/server.packages /src/scripts/install_runtime.sh /usr/local/share/rigloc/
RUN /usr/local/share/rigloc/install_runtime.sh /usr/local/share/rigloc/server.packages
COPY --from=build /out/rigloc-server /out/rigloc-health /usr/local/bin/
# Numeric, so that an orchestrator can verify runAsNonRoot.
USER 10001:10001
ENV RIGLOC_HEALTH_FILE=/tmp/rigloc-health
EXPOSE 50051 50052 9464
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 CMD ["rigloc-health"]
ENTRYPOINT ["rigloc-server", "--listen", "0.0.0.0:50051", "--health-listen", "0.0.0.0:50052", \
            "--health-file", "/tmp/rigloc-health"]
