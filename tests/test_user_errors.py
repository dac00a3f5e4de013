"""One error path for bad input: only ``UserError`` escapes the readers, and the command line turns it into
one line naming the file and field, exit code 2, before any work starts and without leaving files behind."""

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from infravla.cli import main
from infravla.data.store import FORMAT, Dataset
from infravla.errors import UserError, config_from_dict
from infravla.policy.configuration_infravla import InfraVLAConfig
from infravla.sim.config import SimConfig
from infravla.tasks import generators as gen
from infravla.tasks.scenario import Scenario
from infravla.train.finetune import TrainConfig

FUZZ = settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)

# --- property tests: whatever the input, a UserError or nothing --------------------------------
scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=-(10**500), max_value=10**500)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
)
json_like = st.recursive(
    scalars,
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
    max_leaves=12,
)

SEMANTIC = gen.sample_semantic(0, 0)[0].to_dict()
SPATIAL = gen.spatial_testset()[0].to_dict()


def _paths(doc, prefix=()):
    """Every (path) into a JSON document, so a mutation can replace any part of a valid scenario."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


def _replace(doc, path, value):
    if not path:
        return value
    doc = json.loads(json.dumps(doc))
    target = doc
    for k in path[:-1]:
        target = target[k]
    target[path[-1]] = value
    return doc


@st.composite
def mutated_scenarios(draw):
    base = draw(st.sampled_from([SEMANTIC, SPATIAL]))
    path = draw(st.sampled_from(list(_paths(base))))
    return _replace(base, path, draw(json_like))


@FUZZ
@given(st.data())
def test_facility_from_dict_raises_only_facility_errors(data):
    """Any part of the paper's facility file replaced by any JSON value: a facility or one FacilityError line."""
    from infravla import floorplan as fp

    base = fp.PAPER.to_dict()
    doc = _replace(base, data.draw(st.sampled_from(list(_paths(base)))), data.draw(json_like))
    try:
        fp.Facility.from_dict(doc, "f.json")
    except fp.FacilityError as e:
        assert "\n" not in str(e) and str(e).startswith("f.json")


def _only_user_errors(fn, *args):
    try:
        fn(*args)
    except UserError:
        pass


@FUZZ
@given(mutated_scenarios())
def test_scenario_from_dict_raises_only_user_errors(doc):
    _only_user_errors(Scenario.from_dict, doc)


@FUZZ
@given(json_like)
def test_scenario_from_json_structures(doc):
    _only_user_errors(Scenario.from_dict, doc)


@FUZZ
@given(st.binary(max_size=300) | st.text(max_size=300).map(lambda t: t.encode("utf-8", "surrogatepass")))
def test_scenario_load_from_bytes(tmp_path, data):
    f = tmp_path / "scenario.json"
    f.write_bytes(data)
    try:
        Scenario.load(f)
    except UserError as e:
        assert "scenario.json" in str(e) and "\n" not in str(e)


@FUZZ
@given(st.text(max_size=300))
def test_scenario_from_json_text(text):
    _only_user_errors(Scenario.from_json, text)


def _config_docs(cls):
    names = list(cls.__dataclass_fields__)
    return st.dictionaries(st.sampled_from(names) | st.text(max_size=6), json_like, max_size=4) | json_like


@FUZZ
@given(_config_docs(InfraVLAConfig))
def test_policy_config_raises_only_user_errors(doc):
    _only_user_errors(InfraVLAConfig.from_dict, doc)


@FUZZ
@given(_config_docs(SimConfig))
def test_sim_config_raises_only_user_errors(doc):
    _only_user_errors(SimConfig.from_dict, doc)


@FUZZ
@given(_config_docs(TrainConfig))
def test_train_config_raises_only_user_errors(doc):
    # TrainConfig.from_dict itself lives in train/finetune.py; config_from_dict is how the CLI reads it
    _only_user_errors(config_from_dict, TrainConfig, doc, "config.json")


@FUZZ
@given(
    st.dictionaries(st.sampled_from(["format", "task", "snippet_rule", "seed", "sim"]), json_like, max_size=4).map(
        lambda d: {"format": FORMAT, **d}
    )
    | json_like
)
def test_dataset_meta_raises_only_user_errors(tmp_path, meta):
    (tmp_path / "dataset.json").write_text(json.dumps(meta))
    _only_user_errors(Dataset, tmp_path)


@FUZZ
@given(st.binary(max_size=200))
def test_dataset_meta_bytes(tmp_path, data):
    (tmp_path / "dataset.json").write_bytes(data)
    _only_user_errors(Dataset, tmp_path)


def test_valid_configs_still_load():
    assert InfraVLAConfig.from_dict(InfraVLAConfig().to_dict()) == InfraVLAConfig()
    assert SimConfig.from_dict(SimConfig().to_dict()) == SimConfig()
    assert Scenario.from_dict(SEMANTIC).to_dict() == SEMANTIC


# --- the command line on hostile inputs ---------------------------------------------------------
def run(capsys, *args) -> tuple[int, str]:
    capsys.readouterr()
    code = main([str(a) for a in args])
    err = capsys.readouterr().err
    return code, err


def assert_one_line(code, err, *names):
    assert code == 2, err
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("infravla: error: "), err
    for n in names:
        assert n in lines[0], (n, lines[0])


def _listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.fixture
def scenario_files(tmp_path):
    good = tmp_path / "good.json"
    good.write_text(json.dumps(SPATIAL))
    bad = {
        "binary.json": bytes(range(256)),
        "latin1.json": json.dumps({**SPATIAL, "name": "café"}, ensure_ascii=False).encode("latin-1"),
        "digits.json": json.dumps(SPATIAL)
        .replace(f'"x": {json.dumps(SPATIAL["start"]["x"])}', '"x": ' + "7" * 400, 1)
        .encode(),
        "deep.json": b"[" * 100_000,
        "inf.json": json.dumps(_replace(SPATIAL, ("goal", "y"), 1.0)).replace('"y": 1.0', '"y": 1e400').encode(),
    }
    for name, data in bad.items():
        (tmp_path / name).write_bytes(data)
    return tmp_path


@pytest.mark.parametrize(
    "name,field",
    [
        ("binary.json", "not UTF-8"),
        ("latin1.json", "not UTF-8"),
        ("digits.json", "start.x: an integer of 400 digits is not a finite number"),
        ("deep.json", "nested too deeply"),
        ("inf.json", "goal.y: 1e400 is not a finite number"),
    ],
)
def test_cli_hostile_scenarios(capsys, scenario_files, name, field):
    f = scenario_files / name
    assert_one_line(*run(capsys, "scenario", "validate", f), name, field)
    before = _listing(scenario_files)
    assert_one_line(
        *run(
            capsys,
            "rollout",
            "--checkpoint",
            "spatial-stage1",
            "--scenario",
            f,
            "--out",
            scenario_files / "out" / "r.rrd",
            "--quiet",
        ),
        name,
        field,
    )
    assert _listing(scenario_files) == before


def test_cli_eval_names_the_bad_file_among_good_ones(capsys, scenario_files):
    d = scenario_files / "set"
    d.mkdir()
    for i in range(3):
        (d / f"s{i}.json").write_text(json.dumps(SPATIAL))
    (d / "s1.json").write_text(
        json.dumps(_replace(SPATIAL, ("objects",), [{"kind": "box", "x": 1e400, "y": 0}])).replace("Infinity", "1e400")
    )
    assert_one_line(
        *run(capsys, "eval", "--checkpoint", "spatial-stage1", "--scenarios", d, "--quiet"),
        "s1.json",
        "objects[0].x: 1e400 is not a finite number",
    )


@pytest.mark.parametrize(
    "policy,names",
    [
        (None, ["config.json", "must be a JSON object"]),
        ({"d_model": "abc"}, ["config.json", "d_model: 'abc' is not an integer"]),
        ({"n_heads": 3}, ["config.json", "n_heads: 3 does not divide d_model = 128"]),
        ({"cctv_size": -128}, ["config.json", "cctv_size: -128"]),
    ],
)
def test_cli_bad_checkpoint_config(capsys, tmp_path, scenario_files, policy, names):
    from infravla.policy.checkpoint import FORMAT as CKPT

    ck = tmp_path / "ck"
    ck.mkdir()
    doc = [1, 2] if policy is None else {"format": CKPT, "policy": {**InfraVLAConfig().to_dict(), **policy}, "meta": {}}
    (ck / "config.json").write_text(json.dumps(doc))
    assert_one_line(*run(capsys, "eval", "--checkpoint", ck, "--task", "spatial", "--quiet"), *names)
    assert_one_line(
        *run(
            capsys,
            "rollout",
            "--checkpoint",
            ck,
            "--scenario",
            scenario_files / "good.json",
            "--out",
            tmp_path / "r.rrd",
            "--quiet",
        ),
        *names,
    )
    assert not (tmp_path / "r.rrd").exists()


def test_policy_config_fails_at_load_not_forward():
    with pytest.raises(UserError, match="n_heads: 3"):
        InfraVLAConfig(n_heads=3)
    for bad, field in (
        (dict(d_model=True), "d_model"),
        (dict(mlp_ratio=math.nan), "mlp_ratio"),
        (dict(onboard_size=0), "onboard_size"),
        (dict(cctv_size=100), "cctv_size"),
        (dict(lora_dropout=1.5), "lora_dropout"),
    ):
        with pytest.raises(UserError, match=field):
            InfraVLAConfig(**bad)


def test_cli_unwritable_outputs_fail_before_the_run(capsys, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for path, why in (
        ("/proc/x/y.json", "cannot create the folder /proc/x"),
        (afile / "y.json", "is a file, not a folder"),
        (tmp_path, "is a folder"),
    ):
        # a checkpoint that does not exist: the path check must come first, so its message shows
        assert_one_line(*run(capsys, "eval", "--checkpoint", "no-such-ckpt", "--out", path, "--quiet"), "--out", why)
        assert_one_line(
            *run(capsys, "probe", "--checkpoint", "no-such-ckpt", "--task", "spatial", "--out", path, "--quiet"),
            "--out",
            why,
        )
    assert _listing(tmp_path) == ["afile"]


@pytest.mark.parametrize(
    "args,names",
    [
        (["probe", "--task", "spatial", "--confidence", "1.5"], ["--confidence", "1.5", "(0, 1)"]),
        (["probe", "--task", "spatial", "--swap-min", "nan"], ["--swap-min", "nan is not a finite number"]),
        (["probe", "--task", "spatial", "--ablation-min-m", "-1"], ["--ablation-min-m", "-1"]),
        (["eval", "--max-steps", "0"], ["--max-steps 0", "at least 1"]),
        (["eval", "--repeats", "0"], ["--repeats 0", "at least 1"]),
    ],
)
def test_cli_bad_numbers_fail_before_the_run(capsys, args, names):
    assert_one_line(*run(capsys, *args[:1], "--checkpoint", "no-such-ckpt", *args[1:]), *names)


def test_cli_rollout_arguments(capsys, scenario_files):
    good = scenario_files / "good.json"
    before = _listing(scenario_files)
    assert_one_line(
        *run(capsys, "rollout", "--checkpoint", "no-such-ckpt", "--scenario", good, "--max-steps", "0"), "--max-steps 0"
    )
    (scenario_files / "adir").mkdir()
    before = _listing(scenario_files)
    assert_one_line(
        *run(capsys, "rollout", "--checkpoint", "no-such-ckpt", "--scenario", good, "--out", scenario_files / "adir"),
        "--out",
        "is a folder",
    )
    assert_one_line(
        *run(
            capsys,
            "rollout",
            "--checkpoint",
            "no-such-ckpt",
            "--scenario",
            good,
            "--out",
            scenario_files / "out" / "r.rrd",
            "--live",
            "notaurl",
        ),
        "--live",
        "notaurl",
        "rerun+http://",
    )
    assert _listing(scenario_files) == before


def test_recorder_leaves_no_temporary_file(tmp_path):
    from infravla.viz.recording import RecordingError, RolloutRecorder

    sc = Scenario.from_dict(SPATIAL)
    (tmp_path / "adir").mkdir()
    with pytest.raises(RecordingError, match="is a folder"):
        RolloutRecorder(sc, save=tmp_path / "adir")
    with pytest.raises(RecordingError, match="notaurl"):
        RolloutRecorder(sc, save=tmp_path / "r.rrd", live_uri="notaurl")
    assert _listing(tmp_path) == ["adir"]


@pytest.mark.parametrize(
    "setting,names",
    [
        ("--sim.cctv-size=-5", ["--sim.cctv-size", "-5"]),
        ("--sim.onboard-far-m=nan", ["--sim.onboard-far-m", "nan is not a finite number"]),
        ("--sim.onboard-fov-deg=180", ["--sim.onboard-fov-deg", "(0, 180)"]),
    ],
)
def test_cli_datagen_bad_camera_settings(capsys, tmp_path, setting, names):
    out = tmp_path / "ds"
    assert_one_line(
        *run(capsys, "datagen", "--task", "spatial", "--scenes", "1", "--out", out, *setting.split("="), "--quiet"),
        *names,
    )
    assert not out.exists()


def _scene_without_pairs(path):
    import h5py
    import numpy as np

    with h5py.File(path, "w") as f:
        f.attrs["split"] = "train"
        g = f.create_group("traj_0")
        for n in ("onboard", "cctv", "pose", "waypoints", "snippet"):
            g.create_dataset(n, data=np.zeros(2, np.uint8))
        for n in ("success", "shelf_clearance_m", "min_clearance_m", "scenario"):
            g.attrs[n] = 0


@pytest.mark.parametrize(
    "case,names",
    [
        ("list", ["dataset.json", "must be a JSON object", "list"]),
        ("no-task", ["dataset.json", "task: is required"]),
        ("bad-task", ["dataset.json", "task: 'driving'"]),
        ("binary", ["dataset.json", "not UTF-8"]),
        ("no-pairs", ["scene_00000.h5", "pairs: is missing"]),
    ],
)
def test_cli_bad_datasets(capsys, tmp_path, case, names):
    root = tmp_path / "ds"
    (root / "scenes").mkdir(parents=True)
    meta = {"list": [], "no-task": {"format": FORMAT}, "bad-task": {"format": FORMAT, "task": "driving"}}.get(
        case, {"format": FORMAT, "task": "spatial"}
    )
    (root / "dataset.json").write_bytes(b"\xff\xfe{" if case == "binary" else json.dumps(meta).encode())
    if case == "no-pairs":
        _scene_without_pairs(root / "scenes" / "scene_00000.h5")
    assert_one_line(*run(capsys, "dataset", "stats", root), *names)
    assert_one_line(
        *run(capsys, "probe", "--checkpoint", "spatial-stage1", "--task", "spatial", "--data", root, "--quiet"), *names
    )


def test_cli_train_config_errors(capsys, tmp_path):
    cfg = tmp_path / "train.json"
    for doc, names in (
        ([], ["train.json", "must be a JSON object"]),
        ({"steps": "abc"}, ["train.json", "steps: 'abc' is not an integer"]),
        ({"lr": 1e400}, ["train.json", "lr: 1e400 is not a finite number"]),
        ({"policy": {"n_heads": 3}}, ["train.json: policy.n_heads: 3 does not divide"]),
        ({"use_cctv": False}, ["train.json", "unknown training config fields: ['use_cctv']"]),
    ):
        cfg.write_text(json.dumps(doc).replace("Infinity", "1e400"))
        assert_one_line(*run(capsys, "train", "--config", cfg, "--out", tmp_path / "run", "--quiet"), *names)
    cfg.write_text('{"steps": 10}')
    for args, names in (
        (["--steps.x", "1"], ["--steps.x"]),
        (["--steps", "0"], ["--steps: 0 must be at least 1"]),
        (["--policy.n-heads", "3"], ["--policy.n-heads: 3 does not divide"]),
        (["--policy.vision.width", "0"], ["--policy.vision.width: 0"]),
        (["--mix", "1", "2"], ["--mix: [1.0, 2.0] must be three shares"]),
    ):
        assert_one_line(*run(capsys, "train", "--config", cfg, "--out", tmp_path / "run", *args), *names)
    assert_one_line(*run(capsys, "train", "--out", tmp_path / "run"), "--config is required")
    assert not (tmp_path / "run").exists()


def test_a_bug_keeps_its_traceback(monkeypatch):
    import infravla.cli as cli

    def boom(a):
        raise KeyError("a bug, not bad input")

    monkeypatch.setitem(cli.COMMANDS, "checkpoints", (cli.Checkpoints, boom))
    with pytest.raises(KeyError):
        main(["checkpoints"])


def test_cli_out_folder_under_a_file(capsys, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert_one_line(
        *run(capsys, "datagen", "--task", "spatial", "--scenes", "1", "--out", afile / "ds", "--quiet"),
        "--out",
        "is a file, not a folder",
    )
    assert_one_line(*run(capsys, "scenario", "testset", "--task", "spatial", "--out", afile), "--out", "afile")
    assert _listing(tmp_path) == ["afile"]
