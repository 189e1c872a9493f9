"""What the Ray engines (``annotate --engine ray``, ``tune --engine ray``) share: ``ray`` imported lazily
(it is the optional extra ``multilog-bpy[ray]``), the connection to the cluster, and their error."""

from __future__ import annotations

import logging

from .errors import MultilogError


class EngineError(MultilogError):
    """The Ray engine cannot run: ray missing, no cluster at the address (CLI exit 2)."""


def import_ray():
    """The ``ray`` module, or an :class:`EngineError` saying how to get it."""
    try:
        import ray
    except ImportError as e:
        raise EngineError("--engine ray needs the 'ray' package: pip install 'multilog-bpy[ray]' "
                          f"(on every node of the cluster) or use --engine local ({e})") from None
    return ray


def connect(address: str | None):
    """``ray`` connected to the cluster at ``address`` (None: an initialised Ray, else a new local one)."""
    ray = import_ray()
    if not ray.is_initialized():
        try:
            ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise EngineError(f"cannot connect to the Ray cluster at {address or 'a new local instance'}: {e}") \
                from None
    return ray


def ray_map_cameras(address: str | None = None, max_retries: int = 3):
    """A ``map_cameras`` for :func:`multilog_bpy.tuning.tune_session`: one Ray task (one CPU) per camera,
    the arguments every camera shares (session, calibration, trajectories) sent once; results in order."""

    def map_cameras(fn, args_list: list) -> list:
        ray = connect(address)
        remote = ray.remote(num_cpus=1, max_retries=max_retries)(fn)
        shared: dict[int, object] = {}

        def ref(a):
            if isinstance(a, (str, int, float, bool)) or a is None:
                return a
            if id(a) not in shared:
                shared[id(a)] = ray.put(a)
            return shared[id(a)]

        try:
            return ray.get([remote.remote(*[ref(a) for a in args]) for args in args_list])
        except ray.exceptions.RayTaskError as e:
            if isinstance(e.cause, MultilogError):
                raise e.cause from None
            raise

    return map_cameras
