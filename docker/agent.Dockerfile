# agent: trains and evaluates hardline's learners, on env-servers given by --server.
#
# Built by docker/build like env-server.Dockerfile (see there): the release `agent` binary,
# `env-health` (to wait for servers), the libraries `ldd` names, the host's CA bundle for
# https:// servers with public certificates, the user `hardline` (65532), and /runs (owned
# by it) for run folders: mount a volume there to keep them.
#
#   docker build -f docker/agent.Dockerfile -t hardline/agent target/docker
#   docker run --rm -v runs:/runs hardline/agent train --env cartpole-v1 --algo ppo \
#       --server dns:///env-server:50051 --out /runs/cartpole

FROM scratch AS rootfs
ADD agent-rootfs.tar /

FROM scratch
COPY --from=rootfs / /
USER 65532:65532
WORKDIR /runs
# A batch job: its health is its exit status.
HEALTHCHECK NONE
ENTRYPOINT ["/usr/local/bin/agent"]
CMD ["--help"]
