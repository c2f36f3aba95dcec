# Bearer tokens. `tokens` is env-server's --auth-tokens file (`<token> <tenant>` per line);
# `agent-token` is the agents' token (HARDLINE_TOKEN). Replace the placeholder before applying:
#   T=$(head -c 32 /dev/urandom | base64 | tr -d '/+=')
#   kubectl -n hardline create secret generic env-server-auth \
#     --from-literal=tokens="$T agents" --from-literal=agent-token="$T" --dry-run=client -o yaml
apiVersion: v1
kind: Secret
metadata:
  name: env-server-auth
  labels:
    app.kubernetes.io/part-of: hardline
type: Opaque
stringData:
  tokens: "REPLACE-WITH-A-RANDOM-TOKEN agents\n"
  agent-token: "REPLACE-WITH-A-RANDOM-TOKEN"
