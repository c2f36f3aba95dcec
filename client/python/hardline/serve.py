"""``python -m hardline.serve [env-server flags]``: env-server itself (the Rust server, from
the native module), so a machine with only Python hosts envs for remote agents. The flags are
env-server's (``--grpc-addr``, ``--http-addr``, ``--auth-tokens``, ``--tls-cert``, …; ``--help``
lists them); it serves until SIGINT or SIGTERM.
"""

from __future__ import annotations

import sys
from typing import Optional, Sequence


def main(argv: Optional[Sequence[str]] = None) -> int:
    try:
        from hardline import _native  # type: ignore[attr-defined]
    except ImportError:
        print("hardline.serve needs the native module, which this installation was built without "
              "(reinstall with cargo available: pip install ./client/python)", file=sys.stderr)
        return 2
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        _native.serve(["env-server", *args])
    except _native.NativeError as e:
        # clap's own output (--help, a bad flag) is the message.
        _, message = e.args
        print(message, file=sys.stderr)
        return 0 if args and args[0] in ("--help", "-h", "--version", "-V") else 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
