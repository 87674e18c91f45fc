# rigloc-server container. Build:  docker build -t rigloc .   (or: podman build -t rigloc .)
# Run:    docker run -p 50051:50051 -p 9464:9464 -v /maps:/maps:ro -v /etc/rigloc:/etc/rigloc:ro rigloc \
#           --map /maps/city.rlm --tls-cert /etc/rigloc/tls.crt --tls-key /etc/rigloc/tls.key \
#           --tokens /etc/rigloc/tokens --metrics-listen 0.0.0.0:9464
# (deploy/kubernetes.yaml does the same from Secrets; deploy/podman.sh smoke runs it for real).
# All dependencies are Debian 12 packages; nothing is downloaded at build time besides apt.
FROM debian:12 AS build
WORKDIR /src
COPY scripts/install_deps.sh scripts/install_deps.sh
RUN ./scripts/install_deps.sh --no-colmap && rm -rf /var/lib/apt/lists/*
COPY . .
RUN cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DRIGLOC_BUILD_TESTS=OFF -DRIGLOC_BUILD_BENCH=OFF \
 && cmake --build build -j"$(nproc)" --target rigloc-server rigloc-client rigloc

FROM debian:12-slim
RUN apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
      libgrpc++1.51 libprotobuf32 libopencv-core406 libopencv-imgproc406 libopencv-imgcodecs406 libopencv-features2d406 \
      libceres3 libopengv1 libflann1.9 libspdlog1.10 libsqlite3-0 \
      libprometheus-cpp-core1.0 libprometheus-cpp-pull1.0 libgeographiclib23 libtbb12 libcairo2 libhiredis0.14 \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 rigloc
COPY --from=build /src/build/server/rigloc-server /src/build/client/rigloc-client \
                  /src/build/tools/rigloc/rigloc /usr/local/bin/
USER rigloc
EXPOSE 50051 9464
# For a plaintext server (--insecure); with TLS, probe with --tls-ca and --tls-server-name as
# deploy/kubernetes.yaml does.
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s \
  CMD ["rigloc-client", "health", "--server", "127.0.0.1:50051", "--timeout", "2"]
ENTRYPOINT ["rigloc-server", "--listen", "0.0.0.0:50051"]
