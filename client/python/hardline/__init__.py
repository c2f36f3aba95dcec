"""Python client of hardline env-server.

* :class:`Client` — every call of the hardline.v1 protocol, with errors raised as
  :class:`HardlineError` carrying the server's status code and message.
* :mod:`hardline.gym` — ``make`` (a ``gymnasium.Env``), ``make_vec`` (a
  ``gymnasium.vector.VectorEnv`` with same-step autoreset) and ``SafeEnv`` (Safety-Gymnasium's
  six-tuple ``step``): in this process by default (the native module), on an env-server with
  ``server="host:port"``.
* ``python -m hardline.serve`` — env-server itself, from the same wheel.
* :func:`resolve` — the servers behind ``dns:///host:port`` (a Kubernetes headless Service),
  one ``ip:port`` per address, to spread instances over.
* Importing it registers every env id with Gymnasium as ``hardline/<id>``
  (:mod:`hardline.registration`): ``gymnasium.make("hardline/highway-v0", server=...)``.
"""

from hardline.client import Client, Handle, HardlineError, Rollout, Spec
from hardline.discovery import resolve
from hardline.registration import register_envs

register_envs()

__all__ = ["Client", "Handle", "HardlineError", "Rollout", "Spec", "resolve"]
try:
    # The one version source: the Cargo workspace's, which maturin writes into the metadata.
    from importlib.metadata import version as _version

    __version__ = _version("hardline")
except Exception:  # run from the source tree without installing
    __version__ = "0+unknown"
