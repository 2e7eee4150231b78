"""``python -m gs4.warmup`` compiles every numba kernel of the package (run by scripts/setup.sh)."""

import subprocess
import sys
from pathlib import Path

import gs4

PKG = Path(gs4.__file__).parent

CHECK = r"""
import importlib, numba
from numba.core.registry import CPUDispatcher
from gs4.warmup import compile_kernels
compile_kernels()
missing = []
for name in {modules!r}:
    mod = importlib.import_module(name)
    for attr, obj in vars(mod).items():
        if isinstance(obj, CPUDispatcher) and obj.__module__ == name and obj.targetoptions.get("inline") != "always":
            if not obj.signatures:
                missing.append(name + "." + attr)
print("MISSING", missing)
"""


def test_warmup_compiles_every_numba_kernel():
    """In a fresh process (so no other test has compiled anything), compile_kernels leaves
    no jitted function of the package's numba modules uncompiled. A module that starts
    using numba must be listed here, and the warm-up must reach its kernels."""
    modules = sorted(
        ".".join(p.relative_to(PKG.parent).with_suffix("").parts)
        for p in PKG.rglob("*.py")
        if "@njit" in p.read_text() or "@nb.njit" in p.read_text()
    )
    assert modules == [
        "gs4.data.synthetic.kernels", "gs4.metrics._ssim_kernel", "gs4.models._stem_kernel", "gs4.render._kernels", "gs4.render._project_kernels",
    ]
    out = subprocess.run([sys.executable, "-c", CHECK.format(modules=modules)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "MISSING []" in out.stdout, out.stdout
