# Tandem runtime image: the three programs and the shared libraries they link.
#
# There is no registry on the project's machines, so by default the image starts FROM
# scratch and docker/build-image.sh fills rootfs/ with the release binaries and their
# libraries (found with ldd). With a registry, build on any glibc base instead:
#   docker build --build-arg BASE=debian:bookworm-slim -f docker/Dockerfile docker/
ARG BASE=scratch
FROM ${BASE}
COPY rootfs/ /
ENV RUST_LOG=info
# No shell in a scratch image: every service names its program as entrypoint.
ENTRYPOINT ["/usr/local/bin/walker-agent"]
