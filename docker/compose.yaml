# Two env-servers and an agent that trains against both (docker/README.md):
#
#   docker/build && docker compose -f docker/compose.yaml up --abort-on-container-exit
#
# The agent starts once both servers' health checks pass (grpc.health.v1 through env-health,
# the images' HEALTHCHECK) and spreads its instances over them. The servers publish no port:
# only the agent, on the project's network, reaches them (plaintext without tokens, so the
# servers warn; docker/k8s runs them with a token and optionally TLS).
services:
  env-a:
    image: hardline/env-server:${HARDLINE_TAG:-dev}
    read_only: true
    stop_grace_period: 10s
  env-b:
    image: hardline/env-server:${HARDLINE_TAG:-dev}
    read_only: true
    stop_grace_period: 10s
  agent:
    image: hardline/agent:${HARDLINE_TAG:-dev}
    depends_on:
      env-a:
        condition: service_healthy
      env-b:
        condition: service_healthy
    command:
      - train
      - --env=cartpole-v1
      - --algo=ppo
      - --steps=4096
      - --num-envs=8
      - --set=on_policy.steps_per_epoch=512
      - --server=http://env-a:50051
      - --server=http://env-b:50051
      - --out=/runs/cartpole-ppo
      - --overwrite
    volumes:
      - runs:/runs
volumes:
  runs: {}
