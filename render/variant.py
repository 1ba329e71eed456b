"""Choosing the Mitsuba variant.

``llvm_ad_rgb`` is the default: it needs LLVM >= 17 in practice (drjit rejects 14, and 15/16 abort
the process on the first render on AVX2 CPUs), so Debian's libllvm19 is located and pointed to
before Mitsuba is imported. ``cuda_ad_rgb`` is used only when asked for. Without a usable LLVM the
renderer falls back to ``scalar_rgb`` (about 3x slower, full-frame rendering only) with one warning.
"""

from __future__ import annotations

import glob
import logging
import os
import re

log = logging.getLogger(__name__)

LLVM_PATH = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"
VARIANTS = ("auto", "llvm_ad_rgb", "cuda_ad_rgb", "scalar_rgb")
ALIASES = {"llvm": "llvm_ad_rgb", "cuda": "cuda_ad_rgb", "gpu": "cuda_ad_rgb", "scalar": "scalar_rgb"}
_MIN_LLVM = 17

_warned = False


class VariantError(RuntimeError):
    """The requested Mitsuba variant cannot run on this machine."""


def find_llvm() -> str | None:
    """Path of a libLLVM that drjit can use, or None.

    ``DRJIT_LIBLLVM_PATH`` wins when set. Otherwise the newest ``libLLVM`` >= 17 in the usual
    library folders (drjit's own search may pick an older, crashing one when several are installed).
    """
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        return env if os.path.exists(env) else None
    if os.path.exists(LLVM_PATH):
        return LLVM_PATH
    best = None
    for path in glob.glob("/usr/lib/*/libLLVM*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*"):
        m = re.search(r"libLLVM-?(\d+)", os.path.basename(path))
        if m and int(m.group(1)) >= _MIN_LLVM and (best is None or int(m.group(1)) > best[0]):
            best = (int(m.group(1)), path)
    return best[1] if best else None


def select_variant(requested: str = "auto") -> str:
    """Set and return the Mitsuba variant.

    Args:
        requested: ``auto`` (llvm_ad_rgb if a usable LLVM is found, else scalar_rgb with a warning),
            or one of ``llvm_ad_rgb``, ``cuda_ad_rgb``, ``scalar_rgb`` (aliases ``llvm``, ``cuda``,
            ``gpu``, ``scalar``). An explicit variant that cannot start raises instead of falling back.

    Raises:
        VariantError: unknown name, or an explicit variant that does not start here.
    """
    global _warned
    name = ALIASES.get(requested, requested)
    if name not in VARIANTS:
        raise VariantError(f"unknown variant {requested!r}; choose one of {', '.join(VARIANTS)}")
    llvm = find_llvm()
    if llvm and not os.environ.get("DRJIT_LIBLLVM_PATH"):
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm
    import mitsuba as mi

    if name == "auto":
        if llvm:
            try:
                mi.set_variant("llvm_ad_rgb")
                return "llvm_ad_rgb"
            except (ImportError, AttributeError) as e:
                reason = str(e).splitlines()[0]
        else:
            reason = f"no libLLVM >= {_MIN_LLVM} found (run render/install_llvm.sh)"
        if not _warned:
            log.warning(
                "Mitsuba llvm_ad_rgb unavailable (%s): rendering with scalar_rgb, about 3x slower", reason
            )
            _warned = True
        mi.set_variant("scalar_rgb")
        return "scalar_rgb"
    if name == "llvm_ad_rgb" and not llvm:
        raise VariantError(f"variant llvm_ad_rgb needs libLLVM >= {_MIN_LLVM}; run render/install_llvm.sh")
    try:
        mi.set_variant(name)
    except (ImportError, AttributeError) as e:
        raise VariantError(f"variant {name} does not start here: {str(e).splitlines()[0]}") from e
    return name
