"""ria.eval, ria.audit and ria.baselines against the JSON files the commands write for
the same model and data, and ria.from_state_dict against the checkpoint it came from."""

import json
import subprocess

import numpy as np
import pytest

import ria
from test_ria import IMAGE, WEIGHTS, cli


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A small synthetic data set with its scene file (the audit's counterfactuals)."""
    out = tmp_path_factory.mktemp("data") / "scenes"
    cli("generate", "--out", str(out), "--count", "40", "--seed", "5")
    return out


@pytest.fixture(scope="module")
def model():
    return ria.load(str(WEIGHTS))


def cli_json(tmp_path, *args):
    out = tmp_path / "report.json"
    cli(*args, "--json", str(out))
    return json.loads(out.read_text())


def test_eval_is_the_commands_json(model, data, tmp_path):
    got = ria.eval(model, str(data), bootstrap=50, beam=2)
    want = cli_json(
        tmp_path, "eval", "--weights", str(WEIGHTS), "--data", str(data), "--bootstrap", "50", "--beam", "2"
    )
    assert got == want
    assert got["images"] > 0 and "baselines" in got


def test_audit_is_the_commands_json(model, data, tmp_path):
    flags = dict(count=8, methods_count=2, sanity_count=1, road_count=2, bootstrap=20, ig_steps=4)
    got = ria.audit(model, str(data), **flags)
    argv = [x for k, v in flags.items() for x in (f"--{k.replace('_', '-')}", str(v))]
    want = cli_json(tmp_path, "audit", "--weights", str(WEIGHTS), "--data", str(data), *argv)
    assert got == want


def test_baselines_are_the_commands_json(data, tmp_path):
    got = ria.baselines(str(data), draws=20, seed=7)
    want = cli_json(tmp_path, "baselines", "--data", str(data), "--draws", "20", "--seed", "7")
    assert got == want


def test_a_refused_flag_is_refused_with_the_commands_message(model, data, tmp_path):
    with pytest.raises(ValueError, match="--beam"):
        ria.eval(model, str(data), beam=0)
    with pytest.raises(ValueError, match="--frobnicate"):
        ria.eval(model, str(data), frobnicate=3)
    with pytest.raises(ValueError, match="json"):
        ria.eval(model, str(data), json="x.json")
    with pytest.raises(ValueError, match="mask-share"):
        ria.audit(model, str(data), mask_share=1.5)
    with pytest.raises(FileNotFoundError):
        ria.eval(model, str(tmp_path / "nowhere"))
    with pytest.raises(ValueError, match="split"):
        ria.baselines(str(data), split="dev")


def test_a_state_dict_makes_the_same_model(model):
    params = model.named_parameters()
    again = ria.from_state_dict(params, model.config)
    assert not again.familiarity
    a, b = model.explain(str(IMAGE)), again.explain(str(IMAGE))
    assert a["sentence"] == b["sentence"] and a["log_probs"] == b["log_probs"]
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a["attention"], b["attention"]))
    # float64 arrays are taken, as a checkpoint's F64 tensors are.
    wide = {k: v.astype(np.float64) for k, v in params.items()}
    assert ria.from_state_dict(wide, model.config).explain(str(IMAGE))["log_probs"] == a["log_probs"]


def test_a_state_dict_that_does_not_fit_is_refused(model):
    params, cfg = model.named_parameters(), model.config
    short = dict(params)
    del short["decoder.out.bias"]
    with pytest.raises(ValueError, match="decoder.out.bias"):
        ria.from_state_dict(short, cfg)
    extra = dict(params, **{"decoder.extra": np.zeros(3, np.float32)})
    with pytest.raises(ValueError, match="decoder.extra"):
        ria.from_state_dict(extra, cfg)
    bent = dict(params, **{"decoder.out.bias": np.zeros(2, np.float32)})
    with pytest.raises(ValueError, match="decoder.out.bias"):
        ria.from_state_dict(bent, cfg)
    with pytest.raises(ValueError, match="configuration"):
        ria.from_state_dict(params, dict(cfg, hidden=0))
    with pytest.raises(ValueError, match="dtype"):
        ria.from_state_dict(dict(params, **{"decoder.out.bias": np.array(["a"])}), cfg)


def test_long_calls_draw_a_tqdm_bar_unless_asked_not_to(model, data, capsys):
    pytest.importorskip("tqdm")
    ria.eval(model, str(data), bootstrap=0)
    err = capsys.readouterr().err
    assert "ria.eval" in err and "frame" in err, err
    ria.eval(model, str(data), bootstrap=0, progress=False)
    err = capsys.readouterr().err
    assert "ria.eval" not in err, err
    ria.audit(model, str(data), count=3, methods_count=0, sanity_count=0, road_count=0, bootstrap=0)
    err = capsys.readouterr().err
    assert "ria.audit" in err and "3/3" in err, err


def test_generate_writes_what_the_command_writes(tmp_path):
    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    got = ria.generate(str(ours), count=20, seed=9, counterfactuals=True)
    cli("generate", "--out", str(theirs), "--count", "20", "--seed", "9", "--counterfactuals")
    files = sorted(p.relative_to(ours) for p in ours.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(theirs) for p in theirs.rglob("*") if p.is_file())
    assert all((ours / f).read_bytes() == (theirs / f).read_bytes() for f in files)
    assert got["frames"] == 20 and got["train"] + got["val"] + got["test"] == 20 and got["counterfactuals"] > 0
    with pytest.raises(ValueError, match="refused|holds|--force"):
        ria.generate(str(ours), count=20)
