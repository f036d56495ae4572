"""Type-check the installed layout of dtofsim with mypy.

`cli/`, `renderers/` and `sensors/` install as `dtofsim.cli`, `dtofsim.renderers` and
`dtofsim.sensors` (the package roots in setup.py, `ROOTS`), which mypy cannot follow from the
source tree: it names a module after its folder path below a search root (`mypy_path`,
`explicit_package_bases` and `-p` only add roots, so `cli/main.py` can only be `cli.main`), and it
does not follow setuptools' editable-install import hook. So this lays the package out as it
installs — a temporary folder of symlinks, one per root of setup.py — and runs mypy on it with the
settings in pyproject.toml; paths in the report are given relative to the repository.
Every run starts without a cache: the layout's path changes from run to run, and an incremental
run over a stale cache reported false errors (`Module "dtofsim" has no attribute "renderers"`).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def mapped_roots() -> dict[str, str]:
    """Subpackage of dtofsim → its top-level folder, from setup.py's ROOTS (one source of truth)."""
    sys.path.insert(0, str(ROOT))
    try:
        from setup import ROOTS
    finally:
        sys.path.pop(0)
    return {name.split(".", 1)[1]: folder for name, folder in ROOTS.items() if name != "dtofsim"}


def main() -> int:
    mapped = mapped_roots()
    with tempfile.TemporaryDirectory(prefix="dtofsim-mypy-") as tmp:
        pkg = Path(tmp) / "dtofsim"
        pkg.mkdir()
        for entry in (ROOT / "dtofsim").iterdir():
            if entry.name != "__pycache__":
                os.symlink(entry, pkg / entry.name)
        for sub, folder in mapped.items():
            os.symlink(ROOT / folder, pkg / sub)
        cmd = [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
               "--cache-dir", str(Path(tmp) / ".mypy_cache"), str(pkg)]
        run = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
        out = (run.stdout + run.stderr).replace(str(pkg) + os.sep, "dtofsim/")
        for sub, folder in mapped.items():
            out = out.replace(f"dtofsim/{sub}/", f"{folder}/")
        sys.stdout.write(out)
        return run.returncode


if __name__ == "__main__":
    sys.exit(main())
