"""``bouncecomp place``: a local page for placing a throw by pointing at the photo.

``server.py`` is the server and its JSON API; ``static/`` holds the page it serves.
"""
from .server import PlaceSession, make_server, serve

__all__ = ["PlaceSession", "make_server", "serve"]
