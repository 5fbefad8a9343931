"""data/ is a manifest: every result table says what made each row, data/README.md lists every
entry, and docs/results.md is what docs/make_results.py writes from the tables."""

import csv
import importlib.util
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
TABLES = sorted(DATA.glob("*.csv"))


def make_results():
    spec = importlib.util.spec_from_file_location("make_results", ROOT / "docs" / "make_results.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_docs_results_is_what_the_generator_writes():
    assert (ROOT / "docs" / "results.md").read_text() == make_results().render(), (
        "docs/results.md is out of date: run make results")


@pytest.mark.parametrize("path", TABLES, ids=lambda p: p.name)
def test_every_table_names_command_machine_and_date_and_has_no_comments(path):
    text = path.read_text()
    assert not [line for line in text.splitlines() if line.startswith("#")]
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert reader.fieldnames[-3:] == ["command", "machine", "date"]
    assert rows
    for row in rows:
        assert row["command"] and row["machine"] and row["date"]
        assert row["date"] == "unknown" or len(row["date"]) == 10


def test_the_manifest_names_every_entry_of_data():
    manifest = (DATA / "README.md").read_text()
    listed = {line.split("|")[1].strip().strip("`").rstrip("/")
              for line in manifest.splitlines() if line.startswith("| `")}
    entries = {p.name for p in DATA.iterdir() if p.name != "README.md"}
    assert entries <= listed, f"add a row to data/README.md for {sorted(entries - listed)}"
    assert listed <= entries, f"data/README.md lists entries that are gone: {listed - entries}"


def test_each_table_has_one_description_shared_by_the_manifest_and_the_results():
    descriptions = make_results().DESCRIPTIONS
    manifest = (DATA / "README.md").read_text()
    assert set(descriptions) == {p.stem for p in TABLES}
    for stem, sentence in descriptions.items():
        assert sentence in manifest, f"data/README.md's row of {stem}.csv: {sentence!r}"


def test_the_generator_leaves_out_list_columns_and_names_them(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "t.csv").write_text(
        "a,steps,command,machine,date\n1,0.1 0.2 0.3,python x | y,m,2026-01-01\n"
        "2,0.4 0.5 0.6,python x | y,m,2026-01-01\n")
    text = make_results().render(tmp_path)
    assert "## t\n" in text and "| a |\n|---|\n| 1 |\n| 2 |" in text
    assert "`steps`" in text and "0.1 0.2" not in text
    assert text.count("- `python x \\| y` — m, 2026-01-01") == 1
    assert make_results().render(tmp_path) == text  # the same bytes every time


def test_long_floats_are_shown_short_and_the_rest_as_written():
    cell = make_results().cell
    assert cell("3.816202516766668") == "3.816" and cell("12345.67891") == "12346"
    assert cell("0.0123456") == "0.0123" and cell("-155.123456") == "-155.1"
    assert cell("2.5") == "2.5" and cell("0.95") == "0.95" and cell("a|b") == "a\\|b"


def test_the_suite_summary_puts_each_seed_of_ours_beside_the_baselines(tmp_path):
    (tmp_path / "data").mkdir()
    end = ",python -m minidreamer x,m,2026-01-01\n"
    (tmp_path / "data" / "suite_small.csv").write_text(
        "env,seed,steps,return_mean,settings,command,machine,date\n"
        "A-v0,0,100,0.5,default" + end + "A-v0,1,100,0.75,default" + end
        + "A-v0,2,100,-9,other.x=1" + end + "B-v0,0,200,150.2,default" + end)
    text = make_results().suite_summary(tmp_path)
    assert "| `A-v0` | 100 | 0.50 · 0.75 | 0.62 | — | — | — | — |" in text  # other settings out
    assert "No baseline has been run yet" in text
    assert "reward_threshold" not in text  # rows without the column: no table of thresholds
    (tmp_path / "data" / "suite_baselines_small.csv").write_text(
        "env,seed,steps,algo,return_mean,command,machine,date\n"
        "A-v0,0,100,DQN,0.25" + end + "A-v0,1,100,DQN,0.0" + end
        + "A-v0,0,0,random,-0.5" + end + "A-v0,1,0,random,-0.25" + end)
    text = make_results().suite_summary(tmp_path)
    # random play's rows: their own column (the mean over its seeds), not the baseline's
    assert "| `A-v0` | 100 | 0.50 · 0.75 | 0.62 | DQN | 0.25 · 0.00 | 0.12 | -0.38 |" in text
    assert "| `B-v0` | 200 | 150 | 150 | — | — | — | — |" in text


def test_the_suite_summary_says_when_each_seed_reached_the_envs_threshold(tmp_path):
    (tmp_path / "data").mkdir()
    end = ",python -m minidreamer x,m,2026-01-01\n"
    head = "env,seed,steps,return_mean,threshold,threshold_steps,settings" + end.replace(
        ",python -m minidreamer x,m,2026-01-01", ",command,machine,date")
    (tmp_path / "data" / "suite_small.csv").write_text(
        head + "A-v0,0,100,0.5,475.0,8000,default" + end + "A-v0,1,100,0.7,475.0,never,default"
        + end + "B-v0,0,100,0.1,,,default" + end)
    text = make_results().suite_summary(tmp_path)
    assert "registered `reward_threshold`" in text
    assert "| `A-v0` | 475 | 8000 · never | — |" in text
    assert "`B-v0` | 475" not in text and text.count("| `B-v0` |") == 1  # no threshold: one row
