"""The logic of bench/cases.py that the benchmark's figures rest on (the benchmark itself is never run
in a test: nothing is timed here)."""
import importlib.util
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_spec = importlib.util.spec_from_file_location("bench_cases", os.path.join(ROOT, "bench", "cases.py"))
cases = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cases)
RELEASE = os.path.join(ROOT, "scenarios", "paper_release_1p543.toml")


def test_shipped_settings_are_read_from_the_scenario_file(tmp_path):
    """The shipped-settings row of bench/run_benchmark.py: the paper's release scenario pays out 5 m
    elements (winch.element_length; 12 on its 60 m at the start) at 0.05 s steps, so its 120 m cable
    has 24 elements; a copy with 4 m elements and 0.04 s steps gives 30 and 0.04 (read from the
    file, not written into the benchmark), and without winch.element_length the initial element
    length (60 m / 12) is used."""
    assert cases.shipped_settings(RELEASE, 120.0) == (24, 0.05, "implicit")
    with open(RELEASE) as f:
        text = f.read()
    other = tmp_path / "other.toml"
    other.write_text(text.replace("element_length = 5.0", "element_length = 4.0").replace("dt = 0.05 ", "dt = 0.04 "))
    assert cases.shipped_settings(str(other), 120.0) == (30, 0.04, "implicit")
    derived = tmp_path / "derived.toml"
    derived.write_text(text.replace("element_length = 5.0", "").replace("elements = 12 ", "elements = 6 "))
    assert cases.shipped_settings(str(derived), 120.0) == (12, 0.05, "implicit")
