"""benchmarks/_results.py: each benchmark replaces its own section of RESULTS.md and leaves the others."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import _results  # noqa: E402


def test_sections_are_replaced_one_at_a_time(tmp_path):
    path = tmp_path / "RESULTS.md"
    _results.write_section("png_encode", "old numbers 1.0", path)
    _results.write_section("mocap_parse", "parse 2.5 s", path)
    _results.write_section("png_encode", "new numbers 0.5", path)
    text = path.read_text()
    assert text.startswith(_results.HEADER)
    assert "old numbers" not in text and text.count("new numbers 0.5") == 1 and "parse 2.5 s" in text
    assert text.index("## mocap_parse") < text.index("## png_encode")  # sorted by name
    sections = _results.read_sections(path)
    assert sections == {"mocap_parse": "## mocap_parse\n\nparse 2.5 s\n",
                        "png_encode": "## png_encode\n\nnew numbers 0.5\n"}


def _bench(tmp_path, name: str, body: str, run_args: str):
    """A benchmark script ``benchmarks/<name>.py`` recording into tmp_path/RESULTS.md: ``main`` is ``body``,
    ``run_args`` what follows ``main`` in its ``_results.run(main...)`` call."""
    script = tmp_path / "benchmarks" / f"{name}.py"
    script.parent.mkdir()
    script.write_text("import sys\n"
                      f"sys.path.insert(0, {str(REPO / 'benchmarks')!r})\n"
                      "import _results\n"
                      f"_results.RESULTS = __import__('pathlib').Path({str(tmp_path / 'RESULTS.md')!r})\n"
                      f"def main():\n{body}"
                      f"sys.exit(_results.run(main{run_args}))\n")
    return script


def test_run_records_command_machine_and_output(tmp_path):
    script = _bench(tmp_path, "fake_bench", "    print('speed 12.5 images/s', sys.argv[1:])\n"
                                            "    return int(sys.argv[1] == 'fail')\n", "")
    env_path = {"PYTHONPATH": str(REPO)}
    ok = subprocess.run([sys.executable, str(script), "--n", "3"], capture_output=True, text=True,
                        env=env_path, cwd=REPO)
    assert ok.returncode == 0, ok.stderr
    assert "speed 12.5 images/s" in ok.stdout  # still printed
    section = _results.read_sections(tmp_path / "RESULTS.md")["fake_bench"]
    assert "- command: `python benchmarks/fake_bench.py --n 3`" in section
    assert f"{__import__('os').cpu_count()} logical cores" in section and "- date: 20" in section
    assert "speed 12.5 images/s ['--n', '3']" in section
    failed = subprocess.run([sys.executable, str(script), "fail"], capture_output=True, text=True,
                            env=env_path, cwd=REPO)
    assert failed.returncode == 1
    assert _results.read_sections(tmp_path / "RESULTS.md")["fake_bench"] == section  # a failed run writes nothing


def test_a_benchmark_names_its_section_by_its_input(tmp_path):
    """``run(main, section=...)``: each input keeps its own section (qa_faults: one per session)."""
    script = _bench(tmp_path, "per_input", "    print('caught', sys.argv[1])\n",
                    ", section=lambda argv: 'per_input-' + argv[0]")
    for arg in ("a", "b", "a b"):
        subprocess.run([sys.executable, str(script), arg], capture_output=True, text=True,
                       env={"PYTHONPATH": str(REPO)}, cwd=REPO)
    sections = _results.read_sections(tmp_path / "RESULTS.md")
    assert sorted(sections) == ["per_input-a", "per_input-b"]          # 'a b' is no section name: refused
    assert "caught a\n" in sections["per_input-a"] and "caught b\n" in sections["per_input-b"]
    assert "- command: `python benchmarks/per_input.py b`" in sections["per_input-b"]


def test_qa_faults_keeps_one_section_per_session():
    import qa_faults

    assert qa_faults.results_section([]) == "qa_faults"
    assert qa_faults.results_section(["--session", "/work/baseline/demo/session", "--rows", "x"]) == "qa_faults"
    assert qa_faults.results_section(["--session", "/work/demo5/session", "--calibration", "c"]) == "qa_faults-demo5"
    assert qa_faults.results_section(["--session=/data/take 2"]) == "qa_faults-take_2"
