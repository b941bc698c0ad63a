"""The gpdap command surface: every designed command is listed; bad input gives one line, non-zero."""
import subprocess
import sys

from gpdap.cli import COMMANDS, main

DESIGNED = {"calibrate", "run-trial", "replay", "eval", "scene", "train", "doctor"}


def test_help_lists_every_designed_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in DESIGNED:
        assert name in out
    assert DESIGNED <= set(COMMANDS)


def test_every_command_has_help():
    for name in COMMANDS:
        assert main([name, "--help"]) == 0, name


def test_unknown_command_is_an_error():
    r = subprocess.run([sys.executable, "-m", "gpdap.cli", "no-such-command"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "No such command" in r.stderr
    assert "Traceback" not in r.stderr


def test_help_does_not_import_heavy_modules():
    code = "import sys; from gpdap.cli import main; main(['--help']); print('torch' in sys.modules, 'mujoco' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip().splitlines()[-1] == "False False"
