# env-server: hardline environments over gRPC (:50051) and HTTP JSON (:8080).
#
# Built by docker/build, which compiles the release binaries on the host and packs the root
# filesystem with docker/rootfs.py: the binaries, the few libraries `ldd` names (glibc's
# loader, libc, libm, libgcc_s), a passwd with the user `hardline` (65532). No base image is
# pulled: the first stage unpacks that archive onto `scratch` (as Debian's own images are
# made), the second keeps its files and adds only metadata. docker/test-rootfs runs the same
# archive without a daemon.
#
#   docker build -f docker/env-server.Dockerfile -t hardline/env-server target/docker

FROM scratch AS rootfs
ADD env-server-rootfs.tar /

FROM scratch
COPY --from=rootfs / /
# Listen on every interface of the container; the server warns about plaintext and missing
# auth off loopback (give --tls-cert/--tls-key and --auth-tokens; docker/k8s does).
ENV HARDLINE_GRPC_ADDR=0.0.0.0:50051 \
    HARDLINE_HTTP_ADDR=0.0.0.0:8080 \
    RUST_LOG=info
USER 65532:65532
WORKDIR /home/hardline
EXPOSE 50051 8080
# grpc.health.v1 on the gRPC port; `env-health` exits 0 only while the server answers
# SERVING. (A TLS server: override with `env-health https://127.0.0.1:50051 --tls-ca …`.)
HEALTHCHECK --interval=10s --timeout=3s --start-period=5s --retries=3 \
    CMD ["/usr/local/bin/env-health", "127.0.0.1:50051", "--timeout-ms", "2000"]
# SIGTERM drains: GOAWAY to every connection, in-flight calls finish within
# --shutdown-grace-ms (5 s), exit 0 (RELIABILITY.md §6).
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/env-server"]
