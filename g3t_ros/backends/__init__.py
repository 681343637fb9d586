"""Backends by name.  Imported lazily so that ``rgbd`` never pulls in torch."""
from __future__ import annotations

import importlib

from g3t_ros.backends.base import Backend, BackendError
from g3t_ros.backends.options import of as options_of

# name -> "module:class"
_REGISTRY = {
    "rgbd": "g3t_ros.backends.rgbd:RgbdBackend",
    "g3t": "g3t_ros.backends.network:G3TBackend",
    "vggt": "g3t_ros.backends.network:VGGTBackend",
}

BACKEND_NAMES = tuple(_REGISTRY)


def backend_class(name: str) -> type[Backend]:
    """A registered backend name (rgbd, g3t, vggt) or ``package.module:Class``."""
    if ":" not in name:
        try:
            name = _REGISTRY[name]
        except KeyError:
            raise ValueError(f"unknown backend {name!r}; choose one of {', '.join(BACKEND_NAMES)}") from None
    module_name, class_name = name.split(":", 1)
    return getattr(importlib.import_module(module_name), class_name)


def make_backend(name: str, camera=None, **params) -> Backend:
    """Instantiate the backend called ``name`` with keyword parameters (its declared ``options``);
    a ``camera`` (``g3t_ros.io.cameras.CameraPreset``) supplies those of its ``camera_params``
    that ``params`` leave unset.  ValueError names unknown keys and bad values (a plug-in without
    declared options: the keywords its constructor refuses)."""
    cls = backend_class(name)
    if camera is not None:
        implied = camera.backend_params()
        params = {**{k: implied[k] for k in cls.camera_params if k in implied}, **params}
    if cls.options is not None:
        options_of(cls.options, **params)  # every unknown key and bad value at once, before any loading
        return cls(**params)
    try:
        return cls(**params)
    except TypeError as exc:  # a keyword the plug-in's constructor does not take
        raise ValueError(f"backend {name}: {exc}") from None


__all__ = ["Backend", "BackendError", "BACKEND_NAMES", "backend_class", "make_backend"]
