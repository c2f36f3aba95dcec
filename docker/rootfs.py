#!/usr/bin/env python3
"""Assembles the root filesystem of a hardline container image as a tar archive.

The images are built FROM scratch (no base image is pulled): the archive holds the binaries,
the shared libraries `ldd` says they load (glibc's loader, libc, libm, libgcc_s) at the paths
`ldd` names, a passwd/group with the non-root user the images run as, nsswitch.conf (glibc's
resolver reads /etc/hosts, then DNS, from the files the container runtime mounts) and, for the
agent, the host's CA bundle. Owners, modes and times are fixed, so the same binaries give the
same archive. The Dockerfiles unpack this archive as it is (`ADD`), and docker/test-rootfs
runs env-server from the same archive without a daemon.

usage: docker/rootfs.py env-server|agent BIN_DIR OUT.tar
"""

import io
import os
import re
import subprocess
import sys
import tarfile

UID = GID = 65532  # the images' user, `hardline` (the distroless convention for "nonroot")
IMAGES = {
    "env-server": ["env-server", "env-health"],
    "agent": ["agent", "env-health"],
}
CA_BUNDLE = "/etc/ssl/certs/ca-certificates.crt"


def libraries(binary):
    """The absolute paths of the libraries `binary` loads, loader included, per `ldd`."""
    out = subprocess.run(["ldd", binary], capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"rootfs: ldd {binary}: {out.stderr.strip() or out.stdout.strip()}")
    libs = []
    for line in out.stdout.splitlines():
        line = line.strip()
        if "not found" in line:
            sys.exit(f"rootfs: {binary} needs a library that is not installed: {line}")
        m = re.match(r"(?:\S+ => )?(/\S+) \(0x[0-9a-f]+\)$", line)
        if m:
            libs.append(m.group(1))
        elif "statically linked" in line or line.startswith("linux-vdso") or "=> (" in line:
            continue
        elif line:
            sys.exit(f"rootfs: cannot read ldd's line for {binary}: {line!r}")
    return libs


def main():
    if len(sys.argv) != 4 or sys.argv[1] not in IMAGES:
        sys.exit(__doc__.strip().splitlines()[-1])
    image, bin_dir, out_path = sys.argv[1:]
    entries = []  # (path in the image, TarInfo, bytes or None)

    def add_dir(path, mode=0o755, uid=0):
        info = tarfile.TarInfo(path)
        info.type, info.mode, info.uid, info.gid = tarfile.DIRTYPE, mode, uid, uid
        entries.append((path, info, None))

    def add_file(path, data, mode=0o644):
        info = tarfile.TarInfo(path)
        info.size, info.mode = len(data), mode
        entries.append((path, info, data))

    dirs = set()

    def parents(path):
        parts = path.split("/")[:-1]
        for i in range(1, len(parts) + 1):
            d = "/".join(parts[:i])
            if d and d not in dirs:
                dirs.add(d)
                add_dir(d)

    for d in ["tmp"]:
        dirs.add(d)
        add_dir(d, 0o1777)
    home = "home/hardline"
    parents(home + "/x")
    dirs.add(home)
    add_dir(home, 0o755, UID)
    if image == "agent":
        dirs.add("runs")
        add_dir("runs", 0o755, UID)  # the agent's working directory: run folders go here

    libs = []
    for name in IMAGES[image]:
        binary = os.path.join(bin_dir, name)
        if not os.access(binary, os.X_OK):
            sys.exit(f"rootfs: {binary} is missing (build it first: docker/build does)")
        with open(binary, "rb") as f:
            data = f.read()
        parents(f"usr/local/bin/{name}")
        add_file(f"usr/local/bin/{name}", data, 0o755)
        libs += [lib for lib in libraries(binary) if lib not in libs]
    for lib in libs:
        with open(lib, "rb") as f:  # follows symlinks: the image gets the real file's bytes
            data = f.read()
        parents(lib.lstrip("/"))
        add_file(lib.lstrip("/"), data, 0o755)

    parents("etc/passwd")
    add_file("etc/passwd", f"root:x:0:0:root:/root:/sbin/nologin\n"
             f"hardline:x:{UID}:{GID}:hardline:/home/hardline:/sbin/nologin\n".encode())
    add_file("etc/group", f"root:x:0:\nhardline:x:{GID}:\n".encode())
    add_file("etc/nsswitch.conf", b"hosts: files dns\n")
    if image == "agent" and os.path.exists(CA_BUNDLE):
        # `https://` servers without --tls-ca are checked against the platform's roots.
        parents(CA_BUNDLE.lstrip("/"))
        with open(CA_BUNDLE, "rb") as f:
            add_file(CA_BUNDLE.lstrip("/"), f.read())

    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    with tarfile.open(out_path, "w", format=tarfile.GNU_FORMAT) as tar:
        for _, info, data in sorted(entries, key=lambda e: e[0]):
            info.mtime = int(os.environ.get("SOURCE_DATE_EPOCH", "0"))
            info.uname = info.gname = ""
            if info.type != tarfile.DIRTYPE:
                info.uid = info.gid = 0
            tar.addfile(info, io.BytesIO(data) if data is not None else None)
    size = sum(info.size for _, info, _ in entries)
    print(f"{out_path}: {image} root filesystem, {len(entries)} entries, {size / 2**20:.1f} MiB "
          f"({', '.join(IMAGES[image])} + {len(libs)} libraries: {' '.join(libs)})")


if __name__ == "__main__":
    main()
