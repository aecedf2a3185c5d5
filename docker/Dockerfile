# A Debian 12 image with meshikd, built from this checkout:
#   docker build -f docker/Dockerfile -t meshik .
#   docker run -p 8080:8080 meshik
# The build runs the same `make deps` as a developer machine.
FROM debian:12
RUN apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends make ca-certificates
WORKDIR /src
COPY . .
RUN make deps && make && make test
EXPOSE 8080
CMD ["build/meshikd", "--bind", "0.0.0.0", "--port", "8080", "--demo"]
