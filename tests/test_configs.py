"""The fit configs of configs/ and their shared ``base`` files (configs/trainer/): the
``--config`` expansion, its errors, what LightningCLI resolves for every shipped config,
and the pipeline's training sections that name several configs."""

from __future__ import annotations

import hashlib
import re
import sys
from pathlib import Path

import pytest
import yaml
from jsonargparse import get_loader

from semloc.cli import main
from semloc.errors import SemlocInputError
from semloc.fit.lightning_cli import config_files, expand_config_arguments
from semloc.pipeline import fit_stages
from semloc.pipeline.config import validate

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
PIPELINE_FOLDER = CONFIGS / "pipeline"
FIT_CONFIGS = sorted(
    p.relative_to(CONFIGS).as_posix()
    for group in ("netvlad", "segmentation", "fusion", "zoo")
    for p in (CONFIGS / group).glob("*.yaml")
)

CHECKPOINT = "lightning.pytorch.callbacks.ModelCheckpoint"
RETRIEVAL_VALIDATION = "semloc.callbacks.RetrievalValidation"
RESUME_AND_LOGS = [
    (CHECKPOINT, None),  # last.ckpt
    ("lightning.pytorch.callbacks.LearningRateMonitor", None),
    ("semloc.callbacks.EpochTimer", None),
]
# the shared file's callbacks, as (class_path, monitor)
CALLBACKS = {
    "retrieval": [(RETRIEVAL_VALIDATION, None), (CHECKPOINT, "val/recall@5"), *RESUME_AND_LOGS],
    "segmentation": [(CHECKPOINT, "val/miou"), *RESUME_AND_LOGS],
    "segmentation_retrieval": [
        (RETRIEVAL_VALIDATION, None),
        (CHECKPOINT, "val/miou"),
        *RESUME_AND_LOGS,
    ],
    "zoo_retrieval": [(RETRIEVAL_VALIDATION, None), (CHECKPOINT, "val/recall@5")],
    "zoo_segmentation": [(CHECKPOINT, "val/miou")],  # the demo segmenter's own list
}


SEGMENTATION_WITHOUT_QUERIES = ("segmentation/camvid.yaml", "segmentation/synthtown_source.yaml")


def _kind(config: str) -> str:
    """Which callbacks a shipped fit config trains with (a key of CALLBACKS)."""
    group = config.split("/")[0]
    if group in ("netvlad", "fusion"):
        return "retrieval"
    if group == "zoo":
        return "zoo_segmentation" if "deeplab" in config else "zoo_retrieval"
    return "segmentation" if config in SEGMENTATION_WITHOUT_QUERIES else "segmentation_retrieval"


def _print_config(args: list[str], capsys, monkeypatch) -> dict:
    """What LightningCLI resolves for ``semloc fit ARGS`` (its ``--print_config``)."""
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", *args, "--print_config"])
    assert exit_info.value.code in (0, None)
    return yaml.safe_load(capsys.readouterr().out)


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# -------------------------------------------------------------- every shipped config
def test_every_fit_config_has_a_shared_base():
    assert len(FIT_CONFIGS) >= 16
    for config in FIT_CONFIGS:
        files = config_files(CONFIGS / config)
        assert files[-1] == CONFIGS / config
        assert files[0] == (CONFIGS / "trainer" / "common.yaml").resolve(), config


@pytest.mark.parametrize("config", FIT_CONFIGS)
def test_lightning_cli_resolves_the_shared_trainer_block(config, capsys, monkeypatch):
    resolved = _print_config(["--config", str(CONFIGS / config)], capsys, monkeypatch)
    trainer = resolved["trainer"]
    callbacks = [
        (c["class_path"], c.get("init_args", {}).get("monitor")) for c in trainer["callbacks"]
    ]
    assert callbacks == CALLBACKS[_kind(config)]
    assert resolved["seed_everything"] == 0
    assert trainer["devices"] == 1 and trainer["num_sanity_val_steps"] == 0
    name = Path(config).stem
    logger = trainer["logger"]
    assert logger["class_path"] == "lightning.pytorch.loggers.TensorBoardLogger"
    assert logger["init_args"]["name"] == name
    assert trainer["default_root_dir"] == f"{logger['init_args']['save_dir']}/{name}"
    if _kind(config) == "retrieval":  # the thesis: checkpoint radius = negative threshold
        expected = 70.0 if config.startswith("netvlad/malaga") else 25.0
        assert trainer["callbacks"][0]["init_args"]["radius_m"] == expected
    if "last" in [c.get("init_args", {}).get("filename") for c in trainer["callbacks"]]:
        assert trainer["callbacks"][-3]["init_args"]["enable_version_counter"] is False


def test_command_line_fields_override_the_config_and_its_base(capsys, monkeypatch):
    config = str(CONFIGS / "netvlad" / "synthtown_rgb.yaml")
    args = ["--config", config, "--trainer.max_epochs=3", "--trainer.accelerator=cpu"]
    trainer = _print_config(args, capsys, monkeypatch)["trainer"]
    assert trainer["max_epochs"] == 3 and trainer["accelerator"] == "cpu"


# ---------------------------------------------------------------------- expansion
def test_bases_expand_recursively_in_merge_order(tmp_path):
    common = _write(tmp_path / "trainer" / "common.yaml", "seed_everything: 0\n")
    extra = _write(tmp_path / "trainer" / "extra.yaml", "trainer: {max_epochs: 1}\n")
    shared = _write(
        tmp_path / "trainer" / "shared.yaml", "base: common.yaml\ntrainer: {devices: 1}\n"
    )
    leaf = _write(
        tmp_path / "fit" / "leaf.yaml",
        "base: [../trainer/shared.yaml, ../trainer/extra.yaml]\ntrainer: {max_epochs: 2}\n",
    )
    assert config_files(leaf) == [common, shared, extra, leaf]
    for argv in (["fit", "--config", str(leaf), "-x"], ["fit", f"--config={leaf}", "-x"]):
        out = expand_config_arguments(argv)
        assert out[0] == "fit" and out[-1] == "-x"
        values = out[2:-1:2]
        assert out[1:-1:2] == ["--config"] * 4
        assert values[0] == str(common) and values[2] == str(extra)
        assert yaml.safe_load(values[1]) == {"trainer": {"devices": 1}}
        assert yaml.safe_load(values[3]) == {"trainer": {"max_epochs": 2}}


def test_configs_without_base_and_config_strings_pass_unchanged(tmp_path):
    plain = _write(tmp_path / "plain.yaml", "trainer: {max_epochs: 2}\n")
    argv = ["fit", "--config", str(plain), "--config", "{trainer: {devices: 1}}", "-c", "nope"]
    assert expand_config_arguments(argv) == argv[:5] + ["--config", "nope"]


def test_the_config_string_reads_back_as_the_file_does(tmp_path):
    """Values keep their types through the string: jsonargparse's loader reads ``1e-4`` as a
    float, a quoted ``'1e-4'`` or ``'true'`` as a string, a date as a string."""
    _write(tmp_path / "common.yaml", "seed_everything: 0\n")
    body = (
        "model: {init_args: {lr: 1e-4, tag: '1e-4', flag: 'true', enabled: true, none: null,"
        ' day: 2024-01-01, inf: .inf, text: "two\\nlines", n: 3}}\n'
    )
    leaf = _write(tmp_path / "leaf.yaml", "base: common.yaml\n" + body)
    given = expand_config_arguments(["--config", str(leaf)])[-1]
    assert "\n" not in given
    load = get_loader("yaml")
    assert load(given) == load(body)
    assert load(given)["model"]["init_args"]["lr"] == pytest.approx(1e-4)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("base: missing.yaml\n", "base: missing.yaml not found"),
        ("base: 3\n", "base: expected a path or a list of paths, got 3"),
        ("base: [ok.yaml, {a: 1}]\n", "base: expected a path or a list of paths"),
        ("base: ok.yaml\ntrainer: [unclosed\n", "cannot be read, not valid YAML"),
    ],
)
def test_bad_bases_are_one_line_input_errors(tmp_path, text, needle):
    _write(tmp_path / "ok.yaml", "seed_everything: 0\n")
    leaf = _write(tmp_path / "leaf.yaml", text)
    with pytest.raises(SemlocInputError) as error:
        expand_config_arguments(["fit", "--config", str(leaf)])
    message = str(error.value)
    assert message.startswith(f"{leaf}: ") and needle in message
    assert "\n" not in message


def test_a_missing_base_of_a_base_names_the_file_that_names_it(tmp_path):
    shared = _write(tmp_path / "trainer" / "shared.yaml", "base: gone.yaml\n")
    leaf = _write(tmp_path / "leaf.yaml", "base: trainer/shared.yaml\n")
    with pytest.raises(SemlocInputError, match=f"^{shared}: base: gone.yaml not found"):
        config_files(leaf)


def test_a_cycle_of_bases_is_refused(tmp_path):
    a = _write(tmp_path / "a.yaml", "base: b.yaml\n")
    b = _write(tmp_path / "b.yaml", "base: a.yaml\n")
    with pytest.raises(SemlocInputError, match="base: configs form a cycle") as error:
        expand_config_arguments(["--config", str(a)])
    assert f"({a} -> {b} -> {a})" in str(error.value)


def test_semloc_fit_reports_a_bad_base_in_one_line(tmp_path, capsys):
    leaf = _write(tmp_path / "leaf.yaml", "base: missing.yaml\n")
    assert main(["fit", "--config", str(leaf)]) == 2
    err = capsys.readouterr().err.strip()
    missing = tmp_path / "missing.yaml"
    assert err == f"semloc: error: {leaf}: base: missing.yaml not found ({missing})"


# ----------------------------------------------------------------------- pipeline
def _pipeline_raw(fusion_config) -> dict:
    """A minimal pipeline config whose other training sections name the shipped configs."""

    def shipped(config: str) -> dict:
        return {"config": str(CONFIGS / config)}

    return {
        "data": {"synthtown": "tiny"},
        "segmentation": {
            "source": "source-city",
            "teacher": shipped("segmentation/synthtown_source.yaml"),
            "retrain": shipped("segmentation/synthtown_retrain1.yaml"),
        },
        "netvlad": {
            "ld": shipped("netvlad/synthtown_rgb.yaml"),
            "sd": shipped("netvlad/synthtown_seg.yaml"),
        },
        "fusion": {"config": fusion_config},
    }


def test_a_training_section_with_a_list_of_configs_covers_their_bases(tmp_path):
    base = _write(tmp_path / "trainer" / "shared.yaml", "trainer: {devices: 1}\n")
    leaf = _write(tmp_path / "fit" / "leaf.yaml", "base: ../trainer/shared.yaml\n")
    extra = _write(tmp_path / "fit" / "extra.yaml", "trainer: {max_epochs: 1}\n")
    folder = tmp_path / "pipeline"
    raw = _pipeline_raw([str(leaf), "../fit/extra.yaml"])  # relative to the pipeline config
    section = validate(raw, folder)["fusion"]
    assert section["config"] == [str(leaf), str(extra)]
    before = section["config_sha256"]
    base.write_text("trainer: {devices: 2}\n")  # an edit of the shared file ...
    assert validate(raw, folder)["fusion"]["config_sha256"] != before  # ... reruns the stage


def test_a_lone_config_keeps_its_file_digest_and_a_shipped_one_covers_its_bases(tmp_path):
    plain = _write(tmp_path / "plain.yaml", "trainer: {max_epochs: 1}\n")
    section = validate(_pipeline_raw(str(plain)), PIPELINE_FOLDER)["fusion"]
    assert section["config"] == str(plain)  # a string stays a string
    assert section["config_sha256"] == hashlib.sha256(plain.read_bytes()).hexdigest()
    shipped = validate(_pipeline_raw("../fusion/synthtown.yaml"), PIPELINE_FOLDER)["fusion"]
    leaf = CONFIGS / "fusion" / "synthtown.yaml"
    assert shipped["config"] == str(leaf)
    assert shipped["config_sha256"] != hashlib.sha256(leaf.read_bytes()).hexdigest()


@pytest.mark.parametrize(
    ("config", "needle"),
    [
        ([], "fusion.config: expected a path or a list of paths, got []"),
        (3, "fusion.config: expected str or list, got 3"),
        ("missing.yaml", "fusion.config: "),
    ],
)
def test_bad_training_configs_are_refused(config, needle):
    with pytest.raises(SemlocInputError, match="^" + re.escape(needle)):
        validate(_pipeline_raw(config), PIPELINE_FOLDER)


def test_a_missing_base_fails_validation_before_any_stage(tmp_path):
    leaf = _write(tmp_path / "leaf.yaml", "base: missing.yaml\n")
    with pytest.raises(SemlocInputError, match=f"^fusion.config: {leaf}: base: missing.yaml"):
        validate(_pipeline_raw(str(leaf)), PIPELINE_FOLDER)


def test_fit_passes_each_config_as_a_repeated_config_argument(tmp_path, monkeypatch):
    seen = []

    def fake_cli(args):
        seen.append(args)
        last = fit_stages.checkpoint_dir(tmp_path) / "last.ckpt"
        last.parent.mkdir(parents=True, exist_ok=True)
        last.write_bytes(b"")

    monkeypatch.setattr(fit_stages, "run_lightning_cli", fake_cli)
    section = {"config": ["/a.yaml", "/b.yaml"], "overrides": {"trainer": {"max_epochs": 1}}}
    assert fit_stages.fit(section, tmp_path, {}).name == "last.ckpt"
    configs = ["--config", "/a.yaml", "--config", "/b.yaml"]
    assert seen[0][:6] == ["fit", *configs, "--trainer.max_epochs=1"]


PIPELINE_CONFIGS = sorted(PIPELINE_FOLDER.rglob("*.yaml"))


@pytest.mark.parametrize("config", PIPELINE_CONFIGS, ids=lambda p: p.stem)
def test_every_shipped_pipeline_config_validates(config):
    from semloc.pipeline.config import load_config

    cfg = load_config(config)
    assert cfg["netvlad"]["ld"]["config"] and cfg["evaluation"]["radius_m"] > 0


def test_each_ablation_changes_only_what_it_names():
    # configs/pipeline/ablations/: the default benchmark with one part changed (docs/pipeline.md)
    from semloc.pipeline.config import load_config

    default = load_config(PIPELINE_FOLDER / "synthtown_default.yaml")
    ablations = PIPELINE_FOLDER / "ablations"

    def changed(name: str) -> set[str]:
        cfg = load_config(ablations / f"{name}.yaml")
        return {
            f"{section}.{field}"
            for section in ("segmentation", "netvlad")
            for field in cfg[section]
            if cfg[section][field] != default[section][field]
        }

    assert changed("cbst_with_source") == {"segmentation.horizon_adjusted_source"}
    assert changed("cbst_source_multiscale") == {
        "segmentation.horizon_adjusted_source",
        "segmentation.label_scales",
    }
    assert changed("old_training") == {"netvlad.ld", "netvlad.sd"}
    old_step = load_config(ablations / "old_training.yaml")["netvlad"]["sd"]["overrides"]
    assert set(old_step["model"]["init_args"].values()) == {False}
    assert changed("thesis_selection") == {
        "segmentation.selection",
        "segmentation.per_traversal",
        "segmentation.init_from_teacher",
        "segmentation.query_traversals",
        "segmentation.retrain",
    }
    # the demo's Hybrid-VL_FL with semi-hard negatives: its fusion section and nothing else
    demo = load_config(PIPELINE_FOLDER / "synthtown.yaml")
    semi_hard = load_config(ablations / "fusion_semi_hard.yaml")
    assert {k for k in demo if demo[k] != semi_hard[k]} == {"fusion"}
    overrides = semi_hard["fusion"]["overrides"]
    assert overrides.pop("model") == {"init_args": {"negatives": "semi_hard"}}
    assert overrides == demo["fusion"]["overrides"]
