#!/usr/bin/env python3
"""Checks hardline's Kubernetes manifests without a cluster.

`kubectl apply --dry-run=client` needs an API server (it downloads the OpenAPI schema and the
API's resource list), so this renders each kustomization itself — the subset of kustomize the
manifests use: `resources`, `namespace`, JSON 6902 `patches` — and, where kubectl is
installed, checks that `kubectl kustomize` (which runs offline) renders the same objects.
Then every object is checked against the bundled schemas below, written from the Kubernetes
API reference (v1.32) for the fields these manifests use: an unknown field (a typo) or a
wrong type is an error, as the API server's strict field validation makes it. Last, the
cross-references the API cannot check: selectors match their pods, probes and Services name
existing ports, mounts name volumes, Secrets exist (or are listed as made outside kustomize),
every container has memory limits, runs as non-root with a read-only root filesystem, and
env-server's file flags point into mounted volumes.

    docker/k8s/validate.py            # every kustomization under docker/k8s
    docker/k8s/validate.py --self-test  # also: broken copies of the base must be refused

Exit status 0 if all pass. Not a substitute for a live cluster: admission, quotas, images and
scheduling are not checked (docker/README.md).
"""

import copy
import json
import os
import shutil
import subprocess
import sys

import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
# Secrets an overlay names but does not make (cert-manager or `kubectl create secret` does).
EXTERNAL_SECRETS = {"env-server-tls", "env-server-ca"}

# ---- schemas: {field: type} where type is a python type, a nested schema dict, [type] for a
# list, or a set of allowed strings. A key ending in "!" is required. "*": any keys.
INT_OR_STR = (int, str)
META = {"name!": str, "namespace": str, "labels": {"*": str}, "annotations": {"*": str}}
SELECTOR = {"matchLabels": {"*": str}}
EXEC = {"command!": [str]}
PROBE = {"grpc": {"port!": int, "service": str}, "exec": EXEC,
         "httpGet": {"path": str, "port!": INT_OR_STR, "scheme": {"HTTP", "HTTPS"}},
         "initialDelaySeconds": int, "periodSeconds": int, "timeoutSeconds": int,
         "failureThreshold": int, "successThreshold": int}
QUANTITY = (str, int)
RESOURCES = {"requests": {"cpu": QUANTITY, "memory": QUANTITY},
             "limits": {"cpu": QUANTITY, "memory": QUANTITY}}
CONTAINER_SECURITY = {"allowPrivilegeEscalation": bool, "readOnlyRootFilesystem": bool,
                      "runAsNonRoot": bool, "runAsUser": int, "runAsGroup": int,
                      "capabilities": {"drop": [str], "add": [str]}}
ENV_VAR = {"name!": str, "value": str,
           "valueFrom": {"secretKeyRef": {"name!": str, "key!": str, "optional": bool}}}
CONTAINER = {"name!": str, "image!": str, "imagePullPolicy": {"Always", "IfNotPresent", "Never"},
             "command": [str], "args": [str], "env": [ENV_VAR],
             "ports": [{"name": str, "containerPort!": int, "protocol": {"TCP", "UDP", "SCTP"}}],
             "readinessProbe": PROBE, "livenessProbe": PROBE, "startupProbe": PROBE,
             "resources": RESOURCES, "securityContext": CONTAINER_SECURITY,
             "volumeMounts": [{"name!": str, "mountPath!": str, "readOnly": bool}]}
VOLUME = {"name!": str, "emptyDir": {"medium": str, "sizeLimit": QUANTITY},
          "secret": {"secretName!": str, "items": [{"key!": str, "path!": str}],
                     "defaultMode": int},
          "persistentVolumeClaim": {"claimName!": str}}
POD_SPEC = {"containers!": [CONTAINER], "initContainers": [CONTAINER], "volumes": [VOLUME],
            "restartPolicy": {"Always", "OnFailure", "Never"},
            "terminationGracePeriodSeconds": int, "automountServiceAccountToken": bool,
            "serviceAccountName": str,
            "securityContext": {"runAsNonRoot": bool, "runAsUser": int, "runAsGroup": int,
                                "fsGroup": int,
                                "seccompProfile": {"type!": {"RuntimeDefault", "Localhost",
                                                             "Unconfined"}}}}
TEMPLATE = {"metadata": {k.rstrip("!"): v for k, v in META.items()}, "spec!": POD_SPEC}
SCHEMAS = {
    ("v1", "Namespace"): {"metadata!": META},
    ("v1", "Secret"): {"metadata!": META, "type": str, "stringData": {"*": str},
                       "data": {"*": str}},
    ("v1", "Service"): {"metadata!": META, "spec!": {
        "clusterIP": str, "selector": {"*": str}, "type": {"ClusterIP", "NodePort", "LoadBalancer"},
        "publishNotReadyAddresses": bool,
        "ports!": [{"name": str, "port!": int, "targetPort": INT_OR_STR,
                    "protocol": {"TCP", "UDP", "SCTP"}, "appProtocol": str}]}},
    ("apps/v1", "Deployment"): {"metadata!": META, "spec!": {
        "replicas": int, "selector!": SELECTOR, "template!": TEMPLATE,
        "strategy": {"type": {"RollingUpdate", "Recreate"},
                     "rollingUpdate": {"maxUnavailable": INT_OR_STR, "maxSurge": INT_OR_STR}}}},
    ("policy/v1", "PodDisruptionBudget"): {"metadata!": META, "spec!": {
        "maxUnavailable": INT_OR_STR, "minAvailable": INT_OR_STR, "selector!": SELECTOR}},
    ("batch/v1", "Job"): {"metadata!": META, "spec!": {
        "backoffLimit": int, "ttlSecondsAfterFinished": int, "activeDeadlineSeconds": int,
        "parallelism": int, "completions": int, "template!": TEMPLATE}},
}


def check_schema(value, schema, path, errors):
    if isinstance(schema, dict):
        if not isinstance(value, dict):
            errors.append(f"{path}: expected an object, got {type(value).__name__}")
            return
        fields = {k.rstrip("!"): v for k, v in schema.items()}
        for key in schema:
            if key.endswith("!") and key[:-1] not in value:
                errors.append(f"{path}.{key[:-1]}: required")
        for key, v in value.items():
            if "*" in fields:
                check_schema(v, fields["*"], f"{path}.{key}", errors)
            elif key not in fields:
                errors.append(f"{path}.{key}: unknown field")
            else:
                check_schema(v, fields[key], f"{path}.{key}", errors)
    elif isinstance(schema, list):
        if not isinstance(value, list):
            errors.append(f"{path}: expected a list, got {type(value).__name__}")
            return
        for i, v in enumerate(value):
            check_schema(v, schema[0], f"{path}[{i}]", errors)
    elif isinstance(schema, set):
        if value not in schema:
            errors.append(f"{path}: {value!r} is not one of {sorted(schema)}")
    else:
        types = schema if isinstance(schema, tuple) else (schema,)
        # YAML's true/false are bools, which Python also counts as ints: keep them apart.
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            names = "/".join(t.__name__ for t in types)
            errors.append(f"{path}: expected {names}, got {type(value).__name__} {value!r}")


# ---- the kustomize subset -------------------------------------------------------------------

def json_pointer(path):
    return [p.replace("~1", "/").replace("~0", "~") for p in path.lstrip("/").split("/")]


def apply_patch(obj, ops, where):
    for op in ops:
        *parents, last = json_pointer(op["path"])
        node = obj
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        kind = op["op"]
        if kind not in ("add", "replace", "remove"):
            raise SystemExit(f"{where}: patch op {kind!r} is not supported here")
        if isinstance(node, list):
            if kind == "add":
                node.insert(len(node) if last == "-" else int(last), op["value"])
            elif kind == "replace":
                node[int(last)] = op["value"]
            else:
                del node[int(last)]
        else:
            if kind != "add" and last not in node:
                raise SystemExit(f"{where}: {kind} of missing {op['path']}")
            if kind == "remove":
                del node[last]
            else:
                node[last] = op["value"]


def render(directory):
    """The objects a kustomization directory stands for."""
    with open(os.path.join(directory, "kustomization.yaml")) as f:
        k = yaml.safe_load(f)
    known = {"apiVersion", "kind", "namespace", "resources", "patches"}
    if set(k) - known:
        raise SystemExit(f"{directory}: kustomization fields {sorted(set(k) - known)} are "
                         "not supported by this checker")
    objects = []
    for r in k.get("resources", []):
        path = os.path.normpath(os.path.join(directory, r))
        if os.path.isdir(path):
            objects += render(path)
        else:
            with open(path) as f:
                objects += [d for d in yaml.safe_load_all(f) if d is not None]
    for p in k.get("patches", []):
        target = p["target"]
        hits = [o for o in objects if o["kind"] == target["kind"]
                and o["metadata"]["name"] == target["name"]]
        if len(hits) != 1:
            raise SystemExit(f"{directory}: patch target {target} matches {len(hits)} objects")
        apply_patch(hits[0], yaml.safe_load(p["patch"]), directory)
    if "namespace" in k:
        for o in objects:
            if o["kind"] != "Namespace":
                o["metadata"]["namespace"] = k["namespace"]
    return objects


def key(o):
    return (o["kind"], o["metadata"].get("namespace", ""), o["metadata"]["name"])


# ---- cross-references -----------------------------------------------------------------------

def pod_specs(objects):
    for o in objects:
        if o["kind"] in ("Deployment", "Job"):
            yield o, o["spec"]["template"]


def check_references(objects, errors):
    secrets = {o["metadata"]["name"]: o for o in objects if o["kind"] == "Secret"}

    def secret_key(name, k, where):
        if name in EXTERNAL_SECRETS:
            return
        s = secrets.get(name)
        if s is None:
            errors.append(f"{where}: Secret {name!r} is not defined")
        elif k is not None and k not in {**s.get("data", {}), **s.get("stringData", {})}:
            errors.append(f"{where}: Secret {name!r} has no key {k!r}")

    pods = []
    for o, template in pod_specs(objects):
        name = f"{o['kind']}/{o['metadata']['name']}"
        labels = template.get("metadata", {}).get("labels", {})
        pods.append((name, labels, template["spec"]))
        sel = o["spec"].get("selector", {}).get("matchLabels")
        if sel is not None and any(labels.get(k) != v for k, v in sel.items()):
            errors.append(f"{name}: selector {sel} does not match the pod labels {labels}")
        spec = template["spec"]
        if not spec.get("securityContext", {}).get("runAsNonRoot"):
            errors.append(f"{name}: the pod must set securityContext.runAsNonRoot")
        volumes = {v["name"]: v for v in spec.get("volumes", [])}
        for v in volumes.values():
            if "secret" in v:
                for item in v["secret"].get("items", [None]):
                    secret_key(v["secret"]["secretName"], item and item["key"],
                               f"{name} volume {v['name']}")
        for c in spec.get("initContainers", []) + spec["containers"]:
            where = f"{name} container {c['name']}"
            if ":" not in c["image"] or c["image"].endswith(":latest"):
                errors.append(f"{where}: image {c['image']!r} needs a tag other than latest")
            if "memory" not in c.get("resources", {}).get("limits", {}):
                errors.append(f"{where}: no memory limit")
            if "requests" not in c.get("resources", {}):
                errors.append(f"{where}: no resource requests")
            sc = c.get("securityContext", {})
            if not sc.get("readOnlyRootFilesystem") or sc.get("allowPrivilegeEscalation", True):
                errors.append(f"{where}: needs readOnlyRootFilesystem and no privilege escalation")
            mounts = c.get("volumeMounts", [])
            for m in mounts:
                if m["name"] not in volumes:
                    errors.append(f"{where}: mount {m['name']!r} names no volume")
            for e in c.get("env", []):
                ref = e.get("valueFrom", {}).get("secretKeyRef")
                if ref:
                    secret_key(ref["name"], ref["key"], f"{where} env {e['name']}")
            ports = {p.get("name"): p["containerPort"] for p in c.get("ports", [])}
            for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
                grpc = c.get(probe, {}).get("grpc")
                if grpc and grpc["port"] not in ports.values():
                    errors.append(f"{where}: {probe} port {grpc['port']} is not a container port")
            # File flags (--auth-tokens=/path, --tls-cert=…) must point into a mounted volume.
            for a in c.get("args", []):
                flag, _, value = a.partition("=")
                if flag in ("--auth-tokens", "--tls-cert", "--tls-key", "--tls-client-ca",
                            "--tls-ca") and not any(value.startswith(m["mountPath"] + "/")
                                                    for m in mounts):
                    errors.append(f"{where}: {flag} {value} is not in a mounted volume")
    for o in objects:
        name = f"{o['kind']}/{o['metadata']['name']}"
        if o["kind"] == "Service":
            sel = o["spec"].get("selector", {})
            matched = [p for p in pods if all(p[1].get(k) == v for k, v in sel.items())]
            if not matched:
                errors.append(f"{name}: selector {sel} matches no pod template")
            names = {p.get("name") for _, _, spec in matched for c in spec["containers"]
                     for p in c.get("ports", [])}
            for port in o["spec"]["ports"]:
                t = port.get("targetPort")
                if isinstance(t, str) and t not in names:
                    errors.append(f"{name}: targetPort {t!r} names no container port")
        if o["kind"] == "PodDisruptionBudget":
            sel = o["spec"]["selector"]["matchLabels"]
            if not any(all(p[1].get(k) == v for k, v in sel.items()) for p in pods):
                errors.append(f"{name}: selector {sel} matches no pod template")


def validate(objects):
    errors = []
    for o in objects:
        schema = SCHEMAS.get((o.get("apiVersion"), o.get("kind")))
        where = f"{o.get('kind')}/{o.get('metadata', {}).get('name')}"
        if schema is None:
            errors.append(f"{where}: no bundled schema for {o.get('apiVersion')} {o.get('kind')}")
            continue
        check_schema({k: v for k, v in o.items() if k not in ("apiVersion", "kind")}, schema,
                     where, errors)
    if not errors:
        check_references(objects, errors)
    seen = set()
    for o in objects:
        if key(o) in seen:
            errors.append(f"{key(o)}: defined twice")
        seen.add(key(o))
    return errors


def kustomizations():
    for root, _, files in sorted(os.walk(HERE)):
        if "kustomization.yaml" in files:
            yield root


def against_kubectl(directory, objects):
    """kubectl's own kustomize (offline) must render the same objects; None without kubectl."""
    if shutil.which("kubectl") is None:
        return None
    out = subprocess.run(["kubectl", "kustomize", directory], capture_output=True, text=True,
                         timeout=60)
    if out.returncode != 0:
        return [f"kubectl kustomize {directory}: {out.stderr.strip()}"]
    theirs = {key(o): o for o in yaml.safe_load_all(out.stdout) if o}
    ours = {key(o): o for o in objects}
    errors = [f"{k}: only in kubectl's rendering" for k in theirs.keys() - ours.keys()]
    errors += [f"{k}: only in this checker's rendering" for k in ours.keys() - theirs.keys()]
    for k in ours.keys() & theirs.keys():
        if json.dumps(ours[k], sort_keys=True) != json.dumps(theirs[k], sort_keys=True):
            errors.append(f"{k}: renders differently from kubectl kustomize")
    return errors


def self_test(objects):
    """Broken copies of good manifests must each be refused: the checks can fail."""
    def broken(mutate):
        objs = {f"{o['kind']}/{o['metadata']['name']}": o for o in copy.deepcopy(objects)}
        mutate(objs)
        return validate(list(objs.values()))

    def c(objs, name="Deployment/env-server"):
        return objs[name]["spec"]["template"]["spec"]["containers"][0]

    cases = {
        "a misspelt field": lambda o: c(o).update(readinessProbes={}),
        "a port as a string": lambda o: c(o)["ports"][0].update(containerPort="50051"),
        "a selector that misses the pods":
            lambda o: o["Service/env-server"]["spec"]["selector"].update({"app": "x"}),
        "a probe on no port": lambda o: c(o)["livenessProbe"]["grpc"].update(port=1),
        "a missing Secret": lambda o: o.pop("Secret/env-server-auth"),
        "no memory limit": lambda o: c(o)["resources"].pop("limits"),
        "root": lambda o: o["Deployment/env-server"]["spec"]["template"]["spec"]
            ["securityContext"].pop("runAsNonRoot"),
        "an unmounted token file": lambda o: c(o)["volumeMounts"].clear(),
        "an untagged image": lambda o: c(o, "Job/agent-train").update(image="hardline/agent"),
        "a bad restart policy": lambda o: o["Job/agent-train"]["spec"]["template"]["spec"]
            .update(restartPolicy="Sometimes"),
    }
    failures = []
    for what, mutate in cases.items():
        if not broken(mutate):
            failures.append(f"self-test: {what} was not refused")
    return failures, len(cases)


def main():
    failed = False
    for directory in kustomizations():
        rel = os.path.relpath(directory, os.getcwd())
        objects = render(directory)
        errors = validate(objects)
        kubectl = against_kubectl(directory, objects)
        errors += kubectl or []
        tests = ""
        if "--self-test" in sys.argv and not errors and rel.endswith("base"):
            failures, n = self_test(objects)
            errors += failures
            tests = f", {n} broken copies refused" if not failures else ""
        same = ("kubectl not installed: not compared with kubectl kustomize" if kubectl is None
                else "the same objects as kubectl kustomize")
        if errors:
            failed = True
            print(f"FAIL {rel}:")
            for e in errors:
                print(f"  {e}")
        else:
            kinds = ", ".join(sorted(f"{o['kind']}/{o['metadata']['name']}" for o in objects))
            print(f"ok {rel}: {len(objects)} objects ({kinds}); {same}{tests}")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
