# meshik images, multi-stage, Debian 12 (bookworm) throughout.
#
#   docker build -f docker/Dockerfile --target meshikd -t meshik/meshikd .
#   docker build -f docker/Dockerfile --target lb      -t meshik/lb .
#   docker build -f docker/Dockerfile --target test .      # the whole suite
#   docker compose -f docker/compose.yaml up --build       # nginx + 3 replicas
#
# Stages:
#   build    the Makefile's build-time packages (DEB_PKGS' compilers and -dev
#            packages; nodejs/npm for the web front-end), then the daemon and
#            the static front-end.
#   test     build + `make deps` (the rest of DEB_PKGS: chromium, clang,
#            nginx, wrk, ...) + `make test`. Only built when asked for.
#   meshikd  debian:12-slim with only the shared libraries meshikd links
#            (the runtime packages of those -dev packages), the binary and
#            the front-end, as an unprivileged user; /data is the --data-dir
#            volume (shared by every replica).
#   lb       debian:12-slim with Debian's nginx and the one configuration
#            template (docker/nginx.conf.template), rendered at start by
#            docker/nginx-conf.sh from the replicas named on its command line
#            (see compose.yaml).
# Build context: the repository root; docker/Dockerfile.dockerignore keeps
# build outputs, node_modules and test artifacts out of it.

FROM debian:12 AS build
RUN apt-get update -q \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
      make build-essential pkg-config ca-certificates \
      libsuitesparse-dev libopenblas-dev libmicrohttpd-dev libcjson-dev nettle-dev libdraco-dev libcurl4-gnutls-dev \
      nodejs npm \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN make -j"$(nproc)" build/meshikd build/meshik-genmesh web

FROM build AS test
RUN make deps && make test

FROM debian:12-slim AS meshikd
# Runtime halves of DEB_PKGS' -dev packages (what `ldd build/meshikd` names).
RUN apt-get update -q \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
      libcholmod3 libopenblas0-pthread libmicrohttpd12 libcjson1 libnettle8 libdraco7 \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin meshik \
 && mkdir -p /data && chown meshik: /data
COPY --from=build /src/build/meshikd /src/build/meshik-genmesh /usr/local/bin/
COPY --from=build /src/build/web /usr/local/share/meshik/web
USER meshik
VOLUME /data
EXPOSE 8080
# One solve per worker thread; BLAS stays single-threaded inside a solve.
ENV OPENBLAS_NUM_THREADS=1
HEALTHCHECK --interval=5s --timeout=3s --retries=5 \
  CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /healthz HTTP/1.0\\r\\n\\r\\n' >&3 && grep -q ok <&3"]
ENTRYPOINT ["meshikd", "--bind", "0.0.0.0", "--port", "8080", "--web-root", "/usr/local/share/meshik/web"]
CMD ["--data-dir", "/data"]

FROM debian:12-slim AS lb
# nginx's postinst would start the service; debian images ship a
# policy-rc.d that forbids that, as `make deps` does on CI.
RUN apt-get update -q \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends nginx \
 && rm -rf /var/lib/apt/lists/* /etc/nginx/sites-enabled/default
COPY docker/nginx.conf.template docker/nginx-conf.sh /etc/meshik/
EXPOSE 8080
# compose.yaml gives the renderer's arguments (listen port, body cap, replicas).
ENTRYPOINT ["sh", "-c", "mkdir -p /run/nginx-meshik && sh /etc/meshik/nginx-conf.sh --prefix /run/nginx-meshik \"$@\" > /etc/nginx/meshik.conf && exec nginx -c /etc/nginx/meshik.conf -e /dev/stderr", "lb"]
CMD ["--listen", "8080", "--max-body-mb", "64", "--user", "www-data", "meshikd:8080"]
