import csv
import json
import os

import numpy as np
import pytest
import torch

from minidreamer.cli.main import main, run
from minidreamer.cli.parser import build_parser
from minidreamer.training.loop import read_metrics


def test_help_documents_every_flag(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--help"])
    out = capsys.readouterr().out
    for flag in ("--env", "--preset", "--steps", "--out", "--seed", "--device"):
        assert flag in out


def test_train_then_eval_under_tiny(tmp_path, capsys):
    out = str(tmp_path / "run")
    assert main(["train", "--env", "minidreamer/Catch-v0", "--preset", "tiny", "--out", out]) == 0
    assert {"checkpoint.pt", "replay.npz", "metrics.csv", "config.json"} <= set(os.listdir(out))
    capsys.readouterr()
    assert main(["eval", "--checkpoint", f"{out}/checkpoint.pt", "--episodes", "3"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["episodes"] == 3 and -1 <= result["mean"] <= 1 and result["seed"] == 10_000
    # --seed picks the episodes: on the same ones the greedy policy scores the same
    scores = []
    for seed in ("7", "7"):
        assert main(["eval", "--checkpoint", f"{out}/checkpoint.pt", "--episodes", "3",
                     "--greedy", "--seed", seed]) == 0
        scores.append(json.loads(capsys.readouterr().out.strip().splitlines()[-1]))
    assert scores[0] == scores[1] and scores[0]["seed"] == 7


def test_bad_input_is_named(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        main(["train", "--env", "minidreamer/Catch-v0", "--preset", "huge", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="gymnasium cannot make 'Nope-v0'"):
        main(["train", "--env", "Nope-v0", "--preset", "tiny", "--out", str(tmp_path)])
    with pytest.raises(FileNotFoundError, match="no checkpoint at .*missing.pt"):
        main(["eval", "--checkpoint", str(tmp_path / "missing.pt")])
    assert run(["eval", "--checkpoint", str(tmp_path / "missing.pt")]) == 2  # the shell's view
    assert "error: no checkpoint" in capsys.readouterr().err
    (tmp_path / "notes.txt").write_text("mine")  # --out naming a file: refused by name, kept
    out = str(tmp_path / "notes.txt")
    assert run(["train", "--env", "minidreamer/Catch-v0", "--preset", "tiny", "--out", out]) == 2
    assert f"{out!r} is a file, not a run folder" in capsys.readouterr().err
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_worldmodels_command_writes_the_temperature_table(tmp_path, capsys):
    out = str(tmp_path / "wm")
    argv = ["worldmodels", "--preset", "tiny", "--out", out, "--temperatures", "0.5", "1.2"]
    assert main(argv) == 0
    lines = open(os.path.join(out, "temperatures.csv")).read().splitlines()
    assert lines[0].startswith("temperature,inputs,round,dream_mean")
    assert lines[0].endswith(",command,machine,date") and not any(x.startswith("#") for x in lines)
    rows = list(csv.DictReader(lines))
    # each row names the command that reproduces the table: each temperature once, the seed
    assert rows[0]["command"].startswith("python -m minidreamer worldmodels --preset tiny")
    assert rows[0]["command"].endswith("--temperatures 0.5 1.2 --rounds 1 --seed 0")
    assert all(r["machine"] and len(r["date"]) == 10 for r in rows)
    # the preset's one round of the iterative procedure follows the first temperature's C
    assert [row.split(",")[:3] for row in lines[1:]] == [["0.5", "zch", "0"], ["1.2", "zch", "0"],
                                                         ["0.5", "zch", "1"]]
    assert {"vae.pt", "mdnrnn.pt", "latents.npz", "controller_tau0.5_zch_g2.npz"} <= set(
        os.listdir(out))
    assert "controller_tau0.5_zch_g2.npz" in os.listdir(os.path.join(out, "round1"))


def test_worldmodels_bad_flags_are_named(tmp_path):
    out = str(tmp_path / "wm")
    with pytest.raises(ValueError, match="eval_episodes must be a positive int, got 0"):
        main(["worldmodels", "--preset", "tiny", "--out", out, "--eval-episodes", "0"])
    with pytest.raises(ValueError, match="temperature must be >= 0"):
        main(["worldmodels", "--preset", "tiny", "--out", out, "--temperatures", "-1"])
    with pytest.raises(ValueError, match="rounds must be an int >= 0, got -2"):
        main(["worldmodels", "--preset", "tiny", "--out", out + "-r", "--rounds", "-2"])
    assert not os.path.exists(out + "-r")  # refused before any stage ran
    with pytest.raises(ValueError, match="workers=0: a positive number"):
        main(["worldmodels", "--preset", "tiny", "--out", out, "--workers", "0"])


def test_blackouts_command_trains_each_strategy_and_writes_its_table(tmp_path, capsys):
    out = str(tmp_path / "bo")
    argv = ["blackouts", "--preset", "tiny", "--out", out, "--strategies", "raw", "mask",
            "--schedule", "random:0.3:1:2", "--seeds", "3", "4", "--control"]
    assert main(argv) == 0
    lines = open(os.path.join(out, "table.csv")).read().splitlines()
    rows = list(csv.DictReader(lines))
    command = rows[0]["command"]
    assert command.startswith("python -m minidreamer blackouts --preset tiny")
    assert "--schedule random:0.3:1:2" in command and "--seeds 3 4 --control" in command
    assert [(row["strategy"], row["seed"]) for row in rows] == [
        ("raw", "3"), ("mask", "3"), ("control", "3"), ("raw", "4"), ("mask", "4"),
        ("control", "4")]
    assert {f"{s}-{seed}" for s in ("raw", "mask", "control") for seed in (3, 4)} == set(
        os.listdir(out)) - {"table.csv"}
    for row in rows:  # both scores are fractions of the same number of episodes
        for key in ("caught", "caught_clean"):
            assert float(row[key]) * int(row["episodes"]) == pytest.approx(
                round(float(row[key]) * int(row["episodes"])))
    # the control run trained without blackouts; the others under the schedule
    assert "blackout_limit" not in read_metrics(os.path.join(out, "control-3"))
    assert max(read_metrics(os.path.join(out, "raw-3"))["blackout_limit"]) > 0
    with pytest.raises(ValueError, match=r"blackout 'dark'"):
        main(["blackouts", "--preset", "tiny", "--out", out, "--schedule", "dark"])
    with pytest.raises(ValueError, match=r"--steps must be >= 1, got 0"):
        main(["blackouts", "--preset", "tiny", "--out", out, "--steps", "0"])
    with pytest.raises(ValueError, match=r"--seeds must be >= 0, got -1"):
        main(["blackouts", "--preset", "tiny", "--out", out, "--seeds", "0", "-1"])
    with pytest.raises(ValueError, match=r"RunConfig.steps must be >= 1, got 0"):
        main(["train", "--env", "minidreamer/Catch-v0", "--preset", "tiny", "--out", out,
              "--steps", "0"])


def test_precision_flag_sets_every_loop_and_refuses_a_bad_name(monkeypatch, capsys):
    from minidreamer import machine
    from minidreamer.cli.main import main
    monkeypatch.delenv(machine.PRECISION_VAR, raising=False)
    with pytest.raises(ValueError, match=r"'half' \(--precision\) is not one of float32"):
        main(["train", "--env", "minidreamer/Catch-v0", "--out", "x", "--precision", "half"])
    monkeypatch.setenv(machine.PRECISION_VAR, "auto")  # monkeypatch restores it afterwards
    with pytest.raises(ValueError, match="nope/Env-v0"):  # the flag is applied before the env
        main(["train", "--env", "nope/Env-v0", "--out", "x", "--precision", "float32"])
    assert os.environ[machine.PRECISION_VAR] == "float32"
    assert machine.precision() == torch.float32


def test_compile_flag_turns_the_compiled_losses_on(monkeypatch):
    from minidreamer import machine
    from minidreamer.cli.main import main
    monkeypatch.setenv(machine.COMPILE_VAR, "0")  # monkeypatch restores it afterwards
    with pytest.raises(ValueError, match="nope/Env-v0"):  # the flag is applied before the env
        main(["train", "--env", "nope/Env-v0", "--out", "x", "--compile"])
    assert machine.compile_enabled() is True


def test_sigterm_checkpoints_like_ctrl_c(tmp_path):
    """`kill` / `timeout` / a preemption: the run writes its checkpoint and replay, then ends."""
    import signal
    import subprocess
    import sys
    import time
    out = tmp_path / "run"
    env = {**os.environ, "MINIDREAMER_PRESET": "tiny"}
    proc = subprocess.Popen([sys.executable, "-m", "minidreamer", "train", "--env",
                             "minidreamer/Catch-v0", "--steps", "1000000", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.time() + 120
    while not (out / "metrics.csv").exists() and time.time() < deadline:  # training has begun
        time.sleep(0.2)
    assert (out / "metrics.csv").exists(), proc.communicate()[1][-2000:]
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr[-2000:]
    assert "interrupted at env step" in stdout
    step = int(stdout.split("interrupted at env step ")[1].split(":")[0])
    saved = torch.load(out / "checkpoint.pt", weights_only=True)
    assert saved["step"] == step > 0
    assert (out / "replay.npz").exists()
    assert json.loads(stdout.strip().splitlines()[-1])["interrupted"] is True


def test_sigterm_in_train_agent_itself_checkpoints_and_restores_the_handler(tmp_path):
    """A notebook or a user's script (no CLI): train_agent handles SIGTERM as Ctrl-C, then puts
    the default handler back."""
    import signal
    import subprocess
    import sys
    import time
    out = tmp_path / "lib"
    code = ("import dataclasses, signal\n"
            "from minidreamer.run_folder import setup_run\n"
            "from minidreamer.training.loop import train_agent\n"
            "_, agent, run = setup_run('minidreamer/Catch-v0', 'tiny')\n"
            "run = dataclasses.replace(run, steps=10**6, eval_every=100, checkpoint_every=10**6)\n"
            f"s = train_agent(agent, run, {str(out)!r}, progress=False)\n"
            "print('summary', s['interrupted'], s['steps'])\n"
            "print('handler', signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "metrics.csv").exists() and time.time() < deadline:
        time.sleep(0.2)
    assert (out / "metrics.csv").exists(), proc.communicate()[1][-2000:]
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in stdout.splitlines() if " " in line)
    interrupted, step = lines["summary"].split()
    assert interrupted == "True" and int(step) > 0
    assert torch.load(out / "checkpoint.pt", weights_only=True)["step"] == int(step)
    assert lines["handler"] == "True"


def test_suite_command_writes_one_row_per_env_and_seed_and_keeps_them(tmp_path, capsys):
    from minidreamer.studies.suite import COLUMNS

    out, table = str(tmp_path / "suite"), str(tmp_path / "suite.csv")
    argv = ["suite", "--preset", "tiny", "--out", out, "--table", table, "--seeds", "0", "1",
            "--envs", "CartPole-v1", "minidreamer/Catch-v0"]
    assert main(argv) == 0
    with open(table) as f:
        rows = list(csv.DictReader(f))
    assert all(r["command"].startswith("python -m minidreamer suite --preset tiny") for r in rows)
    assert [(r["env"], r["seed"]) for r in rows] == [("CartPole-v1", "0"), ("CartPole-v1", "1"),
                                                     ("minidreamer/Catch-v0", "0"),
                                                     ("minidreamer/Catch-v0", "1")]
    assert list(rows[0]) == [*COLUMNS, "command", "machine", "date"]
    assert all(r["episodes"] == "4" for r in rows)
    # CartPole has gymnasium's reward_threshold (475), out of reach in tiny's 60 steps; Catch none
    assert [(r["threshold"], r["threshold_steps"]) for r in rows] == [("475.0", "never")] * 2 + [
        ("", "")] * 2
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["summary"]
    assert summary["CartPole-v1"]["seeds"] == 2
    before = open(table).read()
    assert main(argv) == 0  # the rows are there: nothing is trained again
    assert open(table).read() == before
    with pytest.raises(ValueError, match="not in the suite"):
        main(["suite", "--preset", "tiny", "--out", out, "--envs", "Nope-v0"])


def test_set_changes_the_agent_is_kept_for_eval_and_names_a_bad_setting(tmp_path, capsys):
    from minidreamer.run_folder import load_run

    out = str(tmp_path / "run")
    argv = ["train", "--env", "minidreamer/Catch-v0", "--preset", "tiny", "--out", out,
            "--set", "world_model.prior_heads=0.5", "actor_critic.entropy=3e-4", "run.seq_len=4"]
    assert main(argv) == 0
    agent, run, _ = load_run(f"{out}/checkpoint.pt")  # what eval rebuilds
    assert agent.config.world_model.prior_heads == 0.5 and run.seq_len == 4
    assert agent.config.actor_critic.entropy == 3e-4
    with pytest.raises(ValueError, match="differ"):  # the same folder without the changes
        main(["train", "--env", "minidreamer/Catch-v0", "--preset", "tiny", "--out", out])
    for bad, says in (("world_model.prior_heads=x", "prior_heads is a float"),
                      ("world_model.nope=1", "PART one of world_model, rssm"),
                      ("brain.size=3", "PART one of"), ("run.seq_len=2.5", "seq_len is a int"),
                      ("world_model.prior_heads", "PART.FIELD=VALUE")):
        with pytest.raises(ValueError, match=says):
            main(["train", "--env", "minidreamer/Catch-v0", "--preset", "tiny",
                  "--out", str(tmp_path / "bad"), "--set", bad])
    assert not os.path.exists(tmp_path / "bad")  # refused before anything was written
    table = str(tmp_path / "suite.csv")
    suite = ["suite", "--preset", "tiny", "--out", str(tmp_path / "s"), "--table", table,
             "--seeds", "0", "--envs", "minidreamer/Catch-v0"]
    assert main(suite + ["--set", "world_model.prior_heads=0"]) == 0
    with open(table) as f:
        rows = list(csv.DictReader(f))
    assert [r["settings"] for r in rows] == ["world_model.prior_heads=0"]
    assert "--set world_model.prior_heads=0" in rows[0]["command"]


def test_two_suite_calls_side_by_side_keep_each_others_rows(tmp_path, monkeypatch):
    from minidreamer.studies import suite

    table = str(tmp_path / "suite.csv")

    def fake_row(env_id, seed, *args, **kwargs):  # another call finishes its row meanwhile
        other = {c: "1" for c in suite.COLUMNS} | {"env": env_id, "seed": "9"}
        suite.write_rows(table, suite.read_rows(table) + [other], "the other call")
        return {c: "0" for c in suite.COLUMNS} | {"env": env_id, "seed": seed}

    monkeypatch.setattr(suite, "suite_row", fake_row)
    suite.run_suite(["CartPole-v1"], [3], "tiny", str(tmp_path / "s"), table, "this call")
    assert sorted(r["seed"] for r in suite.read_rows(table)) == ["3", "9"]


def test_worldmodels_ships_v_and_m_and_evolves_c_in_the_shipped_dream(tmp_path, capsys):
    from minidreamer import presets
    from minidreamer.worldmodels.dream import dream_returns
    from minidreamer.worldmodels.files import load_shipped

    shipped, out = str(tmp_path / "shipped"), str(tmp_path / "wm")
    assert main(["worldmodels", "--preset", "tiny", "--out", out, "--rounds", "0",
                 "--ship", shipped]) == 0
    assert sorted(os.listdir(shipped)) == ["info.json", "mdnrnn.pt", "starts.npz", "vae.pt"]
    info = json.load(open(os.path.join(shipped, "info.json")))
    assert info["command"].endswith(f"--seed 0 --ship {shipped}")
    assert info["episodes"] == presets.tiny().worldmodels.episodes
    assert info["mdnrnn"]["updates"] == presets.tiny().worldmodels.rnn_steps
    for name in ("vae.pt", "mdnrnn.pt"):  # weights and config only, no optimiser state
        assert set(torch.load(os.path.join(shipped, name), weights_only=True)) == {
            "config", "model", "steps"}
    run = presets.tiny().worldmodels
    vae, rnn, starts = load_shipped(run, shipped, "make")
    assert vae.decode(starts[0][:1]).shape == (1, 3, 64, 64)
    assert dream_returns(rnn, run.controller, np.zeros((1, 2 * rnn.config.hidden
                                                        + rnn.z_size + 1)), 2, starts).shape == (1, 2)
    capsys.readouterr()
    c_out = str(tmp_path / "c")
    assert main(["worldmodels", "--preset", "tiny", "--from", shipped, "--out", c_out,
                 "--seed", "1", "--rounds", "0"]) == 0
    rows = list(csv.DictReader(open(os.path.join(c_out, "temperatures.csv"))))
    assert f"--from {shipped} --table" in rows[0]["command"] and "--seed 1" in rows[0]["command"]
    tau = presets.tiny().worldmodels.controller.temperature  # no rollouts, V or M made here:
    assert sorted(os.listdir(c_out)) == [f"controller_tau{tau:g}_zch_g2.npz", "temperatures.csv"]


def test_shipped_v_and_m_refuse_what_does_not_fit(tmp_path):
    from minidreamer import presets
    from minidreamer.worldmodels.files import load_shipped

    shipped = str(tmp_path / "shipped")
    with pytest.raises(FileNotFoundError, match="no shipped vae.pt .* make it again with: CMD"):
        load_shipped(presets.tiny().worldmodels, shipped, "CMD")
    main(["worldmodels", "--preset", "tiny", "--out", str(tmp_path / "wm"), "--rounds", "0",
          "--ship", shipped])
    with pytest.raises(ValueError, match=r"shipped vae of another config \(.*z_size: 8 -> 32"):
        main(["worldmodels", "--preset", "small", "--from", shipped, "--out", str(tmp_path / "c")])
    with pytest.raises(ValueError, match="--rounds 1"):
        main(["worldmodels", "--preset", "tiny", "--from", shipped, "--out", str(tmp_path / "c"),
              "--rounds", "1"])
    with open(os.path.join(shipped, "mdnrnn.pt"), "r+b") as f:
        f.truncate(100)
    with pytest.raises(ValueError, match="mdnrnn.pt' cannot be read .* truncated or corrupt. "
                                         "Make it again with: python -m minidreamer worldmodels"):
        main(["worldmodels", "--preset", "tiny", "--from", shipped, "--out", str(tmp_path / "c"),
              "--rounds", "0"])
    os.remove(os.path.join(shipped, "starts.npz"))
    os.remove(os.path.join(shipped, "mdnrnn.pt"))
    with pytest.raises(FileNotFoundError, match="no shipped mdnrnn.pt"):
        load_shipped(presets.tiny().worldmodels, shipped, "CMD")


def test_result_tables_end_each_row_with_what_made_it(tmp_path):
    from minidreamer.studies import tables

    path = str(tmp_path / "t.csv")
    old = {"a": "1", "command": "python -m minidreamer suite --seeds 0", "machine": "m",
           "date": "2026-01-01"}
    tables.write_csv(path, [old, {"a": "2"}], "python -m minidreamer suite --seeds 1")
    text = open(path).read()
    assert text.startswith("a,command,machine,date\n") and "#" not in text
    rows = tables.read_csv(path)
    assert rows[0] == old  # a row read back keeps its own command, machine and date
    assert rows[1]["command"] == "python -m minidreamer suite --seeds 1"
    assert rows[1]["machine"] == tables.machine_name() and len(rows[1]["date"]) == 10
    # a table of the older form: its comment line names the command of every row
    open(path, "w").write("# python -m minidreamer suite --seeds 2\na,b\n1,2\n")
    assert tables.read_csv(path) == [{"a": "1", "b": "2", "command":
                                      "python -m minidreamer suite --seeds 2",
                                      "machine": "unknown", "date": "unknown"}]
    assert tables.command_line(["suite", "--out", "runs/a b"]) == (
        "python -m minidreamer suite --out 'runs/a b'")
    assert "-core " in tables.machine_name()


def test_set_reads_an_optional_field_as_the_type_it_is_declared_with():
    from minidreamer import presets
    from minidreamer.run_folder import apply_settings

    agent, run = presets.load_preset("tiny").dreamer_for("CartPole-v1")
    assert run.size is None and run.blackout is None  # "*": frames at the env's own side
    _, changed = apply_settings(agent, run, ["run.size=32"])
    assert changed.size == 32 and isinstance(changed.size, int)  # make_env refuses 32.0
    with pytest.raises(ValueError, match="run.size=x"):
        apply_settings(agent, run, ["run.size=x"])
    with pytest.raises(ValueError, match="can't be set from text"):
        apply_settings(agent, run, ["run.blackout=3"])
