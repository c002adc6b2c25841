"""What this process runs on: every installed distribution, Python, the platform, the git
revision, and how the installed set compares with the lock (`requirements/*.txt`).

`harvestbench env` prints it for a bug report and every run folder's `provenance.json` holds it.
As a module it serves the Makefile: `python -m harvestbench.environment diff LOCK` prints every
difference between the running environment and a lock (exit 1 when there is one), and `sync LOCK`
removes what the lock does not name (what an older lock left in a reused `.venv`).
"""

from __future__ import annotations

import hashlib
import os
import platform
import re
import site
import subprocess
import sys
from dataclasses import dataclass
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

# Installed by the venv and the Makefile, not by the lock: pip is pinned in the Makefile and the
# project itself is installed editable from the checkout.
NOT_LOCKED = frozenset({"pip", "harvestbench"})
LOCK_FILES = ("requirements/test.txt", "requirements/core.txt")
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)")


def normalise(name: str) -> str:
    """A distribution name as PEP 503 compares it (`Google_GenAI` == `google-genai`)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _search_path() -> list[str]:
    """`sys.path` less the folders inside a site-packages folder: a package that puts its vendored
    copies on the path (Ray adds `ray/thirdparty_files`, with psutil and colorama, on import) has
    not installed them."""
    sites = [os.path.realpath(p) for p in (*site.getsitepackages(), site.getusersitepackages())]
    out = []
    for entry in sys.path:
        real = os.path.realpath(entry or ".")
        if not any(real != s and real.startswith(s + os.sep) for s in sites):
            out.append(entry)
    return out


def installed() -> dict[str, str]:
    """name -> version of every installed distribution this interpreter sees (first on the path wins)."""
    out: dict[str, str] = {}
    for dist in metadata.distributions(path=_search_path()):
        name, version = _name_version(dist)
        if name and normalise(name) not in out:
            out[normalise(name)] = version
    return dict(sorted(out.items()))


def _name_version(dist: metadata.Distribution) -> tuple[str | None, str]:
    """`Name` and `Version` from the head of a wheel's METADATA (core metadata puts them in its
    first lines: reading them there costs a tenth of `dist.metadata`'s parse of the whole file,
    description included); anything else through `dist.metadata`."""
    text = dist.read_text("METADATA")
    if text is not None:
        fields: dict[str, str] = {}
        for line in text.splitlines():
            if not line.strip():
                break  # the end of the headers
            key, sep, value = line.partition(":")
            if sep and key in ("Name", "Version") and key not in fields:
                fields[key] = value.strip()
                if len(fields) == 2:
                    return fields["Name"], fields["Version"]
    return dist.metadata["Name"], dist.version


def read_lock(path: Path) -> dict[str, str]:
    """name -> pinned version of a pip-compile lock file (`name==version` lines)."""
    out: dict[str, str] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        m = _PIN.match(line.strip())
        if m:
            out[normalise(m.group(1))] = m.group(2)
    return out


def differences(lock: dict[str, str], have: dict[str, str]) -> list[str]:
    """Every way `have` differs from `lock`, one line each, sorted (empty: the same set)."""
    out = []
    for name in sorted(set(lock) | set(have)):
        if name in NOT_LOCKED:
            continue
        want, got = lock.get(name), have.get(name)
        if got is None:
            out.append(f"{name}: locked {want}, not installed")
        elif want is None:
            out.append(f"{name}: installed {got}, not in the lock")
        elif got != want:
            out.append(f"{name}: installed {got}, locked {want}")
    return out


@dataclass(frozen=True)
class LockState:
    file: str  # the lock file, relative to the checkout
    sha256: str
    matches: bool
    differences: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {"file": self.file, "sha256": self.sha256, "matches": self.matches,
                "differences": list(self.differences)}  # fmt: skip


def checkout_root() -> Path | None:
    """The checkout this package runs from (None for an installed wheel: it carries no lock)."""
    root = Path(__file__).resolve().parents[2]
    return root if (root / "pyproject.toml").is_file() and (root / LOCK_FILES[0]).is_file() else None


def lock_state(have: dict[str, str] | None = None) -> LockState | None:
    """The lock the installed set matches (the test lock, else the core lock), or the nearest one
    with its differences; None where no lock file is at hand."""
    root = checkout_root()
    if root is None:
        return None
    have = installed() if have is None else have
    states = []
    for rel in LOCK_FILES:
        path = root / rel
        if path.is_file():
            diff = differences(read_lock(path), have)
            sha = hashlib.sha256(path.read_bytes()).hexdigest()
            states.append(LockState(rel, sha, not diff, tuple(diff)))
    return min(states, key=lambda s: len(s.differences)) if states else None


@cache
def git_revision() -> dict[str, Any]:
    """The checkout's commit and whether its tracked files differ from it (None: not a checkout)."""
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            res = subprocess.run(["git", *args], capture_output=True, text=True, timeout=10, cwd=here)
        except (OSError, subprocess.SubprocessError):
            return None
        return res.stdout if res.returncode == 0 else None

    rev = git("rev-parse", "HEAD")
    if not rev or checkout_root() is None:
        return {"revision": None, "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"revision": rev.strip(), "dirty": None if status is None else bool(status.strip())}


def environment() -> dict[str, Any]:
    """Everything a bug report or a run's provenance needs to say what ran."""
    have = installed()
    lock = lock_state(have)
    return {
        "python": {
            "version": platform.python_version(),
            "implementation": platform.python_implementation(),
            "build": " ".join(platform.python_build()),
            "compiler": platform.python_compiler(),
            "executable": sys.executable,
        },
        "platform": {
            "system": platform.platform(),
            "machine": platform.machine(),
            "libc": " ".join(platform.libc_ver()),
        },
        "git": git_revision(),
        "lock": None if lock is None else lock.to_json(),
        "distributions": have,
    }


def format_environment(env: dict[str, Any]) -> str:
    """`harvestbench env` as text: one fact a line, then every distribution."""
    py, plat, git, lock = env["python"], env["platform"], env["git"], env["lock"]
    rev = git["revision"] or "unknown (not a git checkout)"
    if git["revision"] and git["dirty"]:
        rev += " (with uncommitted changes)"
    lines = [
        f"python       {py['version']} ({py['implementation']}, {py['build']}, {py['compiler']})",
        f"executable   {py['executable']}",
        f"platform     {plat['system']} ({plat['machine']}, {plat['libc'] or 'libc unknown'})",
        f"git          {rev}",
    ]
    if lock is None:
        lines.append("lock         unknown (no lock file beside this installation)")
    else:
        state = "installed set matches it" if lock["matches"] else f"{len(lock['differences'])} differences"
        lines.append(f"lock         {lock['file']} sha256 {lock['sha256']} ({state})")
        lines += [f"  - {d}" for d in lock["differences"]]
    lines.append(f"distributions ({len(env['distributions'])})")
    lines += [f"  {name}=={version}" for name, version in env["distributions"].items()]
    return "\n".join(lines)


def _main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("diff", "sync"):
        print("usage: python -m harvestbench.environment diff|sync LOCK_FILE", file=sys.stderr)
        return 2
    lock = read_lock(Path(argv[1]))
    have = installed()
    diff = differences(lock, have)
    if argv[0] == "diff":
        print("\n".join(diff) if diff else f"the installed set is {argv[1]}")
        return 1 if diff else 0
    extra = [name for name in have if name not in lock and name not in NOT_LOCKED]
    if extra:
        print(f"removing what {argv[1]} does not name: {', '.join(extra)}")
        subprocess.run([sys.executable, "-m", "pip", "uninstall", "-q", "-y", *extra], check=True)
    left = differences(lock, installed())
    if left:
        print("\n".join(["the installed set still differs from the lock:", *left]), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
