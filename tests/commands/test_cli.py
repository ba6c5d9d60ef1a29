import json
import subprocess
import sys

from kerchief.cli import main


def test_help_lists_commands(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "demo" in out


def test_console_script_runs_in_subprocess():
    proc = subprocess.run(
        [sys.executable, "-m", "kerchief.cli", "--version"], capture_output=True, text=True
    )
    assert proc.returncode == 0
    assert proc.stdout.startswith("kerchief ")


def test_json_output_is_strict(capsys):
    assert (
        main(["wrist", "fk", "--alpha-deg", "10", "--beta-deg", "12", "--d-mm", "63", "--json"])
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert isinstance(data, dict)


def test_demo_records_and_processes_a_twin_session(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--duration-s", "3", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    session = tmp_path / "session"
    assert data["session"] == str(session)
    assert data["summary"]["frames"] > 80
    assert (session / "derived" / "summary.json").is_file()
    assert (session / "truth" / "frames.csv").is_file()
    assert main(["demo", "--out", str(tmp_path), "--duration-s", "0.1"]) == 2
    assert "--duration-s" in capsys.readouterr().err
