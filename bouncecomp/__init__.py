"""bouncecomp: throw a virtual ball into a still photo."""
import os as _os

# NumPy's OpenBLAS threads spin for about 2^28 cycles (0.1 s) after each matrix product before they
# sleep, and on two cores that spinning takes a core from the render process and the frame writers
# (0.2-0.6 s of CPU a shot, measured). 2^20 cycles (under a millisecond) keeps them awake between
# the products of one network pass. It sets how long idle threads wait, not how the work is split, so
# every result is the same bits. OpenBLAS reads it when it loads, so it holds when this package is
# imported before NumPy (the command, the render process, batch workers); a value already set wins.
_os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "20")

__version__ = "0.1.0"

__all__ = ["compose", "ShotConfig", "Shot", "write_shot", "__version__"]


def __getattr__(name):
    # Lazy, so `import bouncecomp` stays cheap and the CLI's --help is instant.
    if name in ("compose", "Shot"):
        from . import pipeline
        return getattr(pipeline, name)
    if name == "ShotConfig":
        from .config import ShotConfig
        return ShotConfig
    if name == "write_shot":
        from .export import write_shot
        return write_shot
    raise AttributeError(name)
