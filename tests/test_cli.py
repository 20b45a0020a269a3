import subprocess
import sys

import pytest

import rwref.cli
from rwref.cli import main


def test_help_exits_zero(capsys):
    assert main([]) == 0
    assert "reference" in capsys.readouterr().out


def test_console_script_help():
    r = subprocess.run([sys.executable, "-m", "rwref.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "bench" in r.stdout


def test_reference_list(capsys):
    assert main(["reference", "list"]) == 0


@pytest.mark.parametrize("missing", ["rwref.eval.cli", "rwref.no_such_package.cli"])
def test_a_missing_command_module_is_named(monkeypatch, missing):
    monkeypatch.setattr(rwref.cli, "COMMAND_MODULES", ["rwref.data.cli", missing])
    with pytest.raises(ImportError, match=missing.replace(".", r"\.")) as e:
        main(["--help"])
    assert e.value.name == missing
