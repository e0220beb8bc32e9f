"""Depth estimation behind a registry of named backends."""
from .base import DepthBackend, DepthMap, backend_names, get_backend, register, resolve_name, select_backend

__all__ = ["DepthBackend", "DepthMap", "backend_names", "get_backend", "register", "resolve_name",
           "select_backend"]
