"""CI: the README's install resolves on a machine with nothing installed.

The test command installs into CI's own Python, which already holds most packages, so a
requirement set that pip cannot resolve from scratch would pass there and fail for a new user.
(It did: with `fsspec` and `boto3>=1.35.20` listed beside `s3fs` in the `test` extra, pip 23.2
took the newest boto3, whose botocore no aiobotocore release accepts, backtracked through s3fs
releases into one whose exact fsspec pin the index lacks, and stopped with ResolutionImpossible.
Now the extra names s3fs alone: s3fs pins its fsspec, aiobotocore its botocore, and moto brings
a boto3 that matches.)

This script makes a venv *without* system site-packages, with the pip that Python bundles, and
asks it to resolve what the README installs, `torch==2.13.0` plus `-e ".[test]"`, as a dry run
(nothing is installed; wheels are downloaded to pip's cache). A failure prints pip's last lines
and exits 1. Run: `python3 .ci/resolve_clean.py`.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REQUIREMENTS = ["torch==2.13.0", "-e", ".[test]"]


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="dtofsim-resolve-") as tmp:
        env_dir = Path(tmp) / "venv"
        venv.create(env_dir, with_pip=True, system_site_packages=False)
        pip = [str(env_dir / "bin" / "python"), "-m", "pip"]
        t0 = time.monotonic()
        out = subprocess.run([*pip, "install", "--dry-run", "--quiet", *REQUIREMENTS], cwd=ROOT,
                             capture_output=True, text=True)
        took = time.monotonic() - t0
        version = subprocess.run([*pip, "--version"], capture_output=True, text=True).stdout.split(" from ")[0]
    if out.returncode != 0:
        tail = "\n".join((out.stdout + out.stderr).strip().splitlines()[-25:])
        print(f"resolve_clean: {version} in a bare venv could not resolve {' '.join(REQUIREMENTS)} "
              f"(exit {out.returncode}, {took:.0f} s):\n{tail}", file=sys.stderr)
        return 1
    print(f"resolve_clean: ok, {version} in a bare venv resolves {' '.join(REQUIREMENTS)} ({took:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
