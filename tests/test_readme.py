"""Every script example the README shows runs as written and exits 0.

The bare question commands (``python 2d.py 3``) are run end to end by
test_cli.py; here are the ones with options, as a reader would copy them."""
import re
import shlex
import shutil

import pytest

from conftest import ROOT, run_script

TEXT = (ROOT / "README.md").read_text(encoding="utf-8")
# commands in code blocks (one per line) and in inline `...` spans
FOUND = ({m.strip() for m in re.findall(r"^(python (?:2d|quadrotor)\.py [^#\n`]*)", TEXT, re.M)}
         | {m.strip() for m in re.findall(r"`(python (?:2d|quadrotor)\.py [^`]*)`", TEXT)})
COMMANDS = sorted(c for c in FOUND if len(c.split()) > 3)


@pytest.mark.skipif((ROOT / ".aerial_mobility_release").exists(),
                    reason="a student release: its README is the student one")
def test_the_readme_shows_commands():
    assert len(COMMANDS) >= 6, COMMANDS


@pytest.mark.parametrize("command", COMMANDS)
def test_readme_command_exits_0(command, tmp_path):
    words = shlex.split(command)
    if "--snapshots" in words and shutil.which("chromium") is None:
        pytest.skip("Chromium is not installed (apt-get install -y chromium)")
    proc = run_script(words[1], *words[2:], cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, f"{command}\n{proc.stderr[-2000:]}"
    assert "Traceback" not in proc.stderr
