import subprocess
import sys

from rwref.cli import main


def test_help_exits_zero(capsys):
    assert main([]) == 0
    assert "reference" in capsys.readouterr().out


def test_console_script_help():
    r = subprocess.run([sys.executable, "-m", "rwref.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "bench" in r.stdout


def test_reference_list(capsys):
    assert main(["reference", "list"]) == 0
