"""Depth estimation behind a registry of named backends."""
from .base import DepthBackend, DepthMap, register
from .choose import backend_names, get_backend, resolve_name, select_backend

__all__ = ["DepthBackend", "DepthMap", "backend_names", "get_backend", "register", "resolve_name",
           "select_backend"]
