"""docker/lib.sh: the Debian mirror build-base.sh uses, and the containers.conf Podman gets."""

from __future__ import annotations

import resource
import subprocess
from pathlib import Path

import pytest

LIB = Path(__file__).resolve().parents[2] / "docker" / "lib.sh"


def bash(script: str, **env: str) -> str:
    res = subprocess.run(["bash", "-c", f'. "{LIB}"; {script}'], capture_output=True, text=True, timeout=30,
                         env={"PATH": "/usr/bin:/bin:/usr/sbin:/sbin", **env})
    assert res.returncode == 0, res.stderr
    return res.stdout.strip()


DEB822 = """Types: deb
URIs: http://mirror.example/debian-security
Suites: bookworm-security
Components: main

Types: deb
# a comment inside the stanza
URIs: http://mirror.example/debian
Suites: bookworm bookworm-updates
Components: main
"""


def test_mirror_from_deb822(tmp_path):
    """The stanza whose Suites include bookworm gives the mirror, not the security one before it."""
    (tmp_path / "sources.list.d").mkdir()
    (tmp_path / "sources.list.d" / "debian.sources").write_text(DEB822)
    assert bash(f"apt_mirror {tmp_path} bookworm") == "http://mirror.example/debian"
    assert bash(f"apt_mirror {tmp_path} bookworm-security") == "http://mirror.example/debian-security"


def test_mirror_from_one_line_list(tmp_path):
    """A one-line sources.list with options in brackets gives its URL for the suite."""
    (tmp_path / "sources.list").write_text(
        "# deb http://old.example/debian bookworm main\n"
        "deb [signed-by=/usr/share/keyrings/k.gpg] https://mirror.example/deb bookworm main contrib\n")
    assert bash(f"apt_mirror {tmp_path} bookworm") == "https://mirror.example/deb"


def test_mirror_fallback(tmp_path):
    """With nothing configured for the suite, Debian's own mirror is used."""
    (tmp_path / "sources.list").write_text("deb http://mirror.example/debian bullseye main\n")
    assert bash(f"apt_mirror {tmp_path} bookworm") == "http://deb.debian.org/debian"


def test_podman_conf_uses_hard_nofile_limit(tmp_path):
    """The generated containers.conf asks runc and the host's hard open-files limit, and is exported."""
    conf = tmp_path / "containers.conf"
    out = bash('podman_conf; echo "$CONTAINERS_CONF"', CAGETRACK_CONTAINERS_CONF=str(conf))
    assert out == str(conf)
    text = conf.read_text()
    hard = resource.getrlimit(resource.RLIMIT_NOFILE)[1]
    n = 1048576 if hard == resource.RLIM_INFINITY else hard
    assert f'default_ulimits = ["nofile={n}:{n}", "nproc=32768:32768"]' in text
    assert 'runtime = "runc"' in text


@pytest.mark.parametrize("engine", ["rkt", "lxc"])
def test_unknown_engine_refused(engine):
    """An unknown CAGETRACK_ENGINE stops with a clear error (exit 2)."""
    res = subprocess.run(["bash", "-c", f'. "{LIB}"; select_engine'], capture_output=True, text=True,
                         timeout=30, env={"PATH": "/usr/bin:/bin", "CAGETRACK_ENGINE": engine})
    assert res.returncode == 2 and "must be podman or docker" in res.stderr
