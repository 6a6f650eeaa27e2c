"""Build the demo model zoo: small models trained on SynthTown, their bundles and cards.

    python scripts/build_demo_zoo.py [--only NAME ...] [--work runs/zoo-build]

Everything is reproducible from the repository: the SynthTown sets are generated
(seed 0) when missing, every model is trained with its config in ``configs/zoo/``
(LightningCLI, ``semloc fit``), exported with ``semloc.zoo.export`` and described by a
card ``semloc/zoo/model_cards/<name>.yaml`` whose metrics are measured on the exported
bundle itself. Steps:

1. ``deeplab-synthtown-small``: a 0.6 M-parameter DeepLabV3+ on SynthTown `small` labels;
2. the segmenter's masks of every `small` image (``<work>/masks``, the SD input);
3. ``netvlad-ld-synthtown-small`` / ``netvlad-sd-synthtown-small``: NetVLAD on RGB / on
   those masks, then a 256-d PCA (``semloc pca``);
4. ``netvlad-ld-synthtown-tiny``: the cheapest model, rebuilt by tests/test_zoo.py;
5. ``localizer-synthtown-small``: the three `small` models + the overcast-reference map;
6. ``zoo/samples/``: a few test-split query images with their true positions.

Bundles store weight matrices in float16. The three `small` models are stored once, inside
the localizer bundle (``zoo/bundles/localizer-synthtown-small/models/``, each a complete
model bundle), and their cards point there. A model whose bundle exists is kept unless
named with ``--only`` (then retrained from scratch); the localizer is rebuilt whenever one
of its models is. Runs on the CPU: about an hour on two cores shared with other jobs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from semloc.cli import main as semloc_main
from semloc.data.datasets import mask_path
from semloc.data.readers import read_dataset
from semloc.data.synthtown import generate
from semloc.io import write_json_atomic, write_with_atomic
from semloc.tasks.projection import add_pca
from semloc.zoo.bundle import bundle_size, read_yaml, write_yaml
from semloc.zoo.card_metrics import evaluate_model
from semloc.zoo.cards import CARDS_DIR, REPO_ZOO, bundle_fields
from semloc.zoo.export import export_checkpoint
from semloc.zoo.localizer_export import export_localizer
from semloc.zoo.model import METRICS_FILE, load

REPO = Path(__file__).resolve().parents[1]
DATA = {p: Path("runs") / "data" / f"synthtown-{p}-seed0" for p in ("small", "tiny")}
BUNDLES = REPO_ZOO / "bundles"
PCA_DIM = 256
LOCALIZER = "localizer-synthtown-small"
ROLES = {  # the localizer's models: card name -> role in the localizer bundle
    "deeplab-synthtown-small": "segmentation",
    "netvlad-ld-synthtown-small": "ld",
    "netvlad-sd-synthtown-small": "sd",
}
SAMPLES = ("overcast", "night", "snow")


@dataclass(frozen=True)
class Recipe:
    """How one demo model is made: its config, data, what it is, and its PCA (if any)."""

    name: str
    preset: str
    description: str
    pca_dim: int | None = None

    @property
    def config(self) -> Path:
        return REPO / "configs" / "zoo" / f"{self.name}.yaml"


RECIPES = (
    Recipe(
        "deeplab-synthtown-small",
        "small",
        "DeepLabV3+ (MobileNetV2 encoder cut after stage5, ImageNet init, 64 decoder channels) "
        "for the 11 CamVid classes, trained on SynthTown `small` ground-truth labels (training "
        "split, every traversal): the segmenter of the demo localizer.",
    ),
    Recipe(
        "netvlad-ld-synthtown-small",
        "small",
        "LD-VL: NetVLAD (K = 16) on MobileNetV2 cut after stage5 (ImageNet init), RGB 120x160, "
        f"triplet loss with hard negatives on SynthTown `small`, PCA-whitened to {PCA_DIM}-d.",
        PCA_DIM,
    ),
    Recipe(
        "netvlad-sd-synthtown-small",
        "small",
        "SD-VL: the same NetVLAD on colour-coded segmentations by deeplab-synthtown-small "
        f"(trained on those predicted masks), PCA-whitened to {PCA_DIM}-d.",
        PCA_DIM,
    ),
    Recipe(
        "netvlad-ld-synthtown-tiny",
        "tiny",
        "LD-VL: NetVLAD (K = 8) on MobileNetV2 cut after stage5, RGB 72x96, one epoch on "
        "SynthTown `tiny`: the cheapest model, which tests rebuild from this card's config.",
    ),
)


def _data(preset: str) -> Path:
    if not (DATA[preset] / "manifest.csv").is_file():
        generate(preset, DATA[preset], seed=0)
    return DATA[preset]


def _fit(recipe: Recipe, work: Path) -> Path:
    """Train from scratch with the recipe's config; the best checkpoint."""
    run = work / recipe.name
    shutil.rmtree(run, ignore_errors=True)
    args = ["fit", "--config", str(recipe.config)]
    args += [f"--trainer.logger.init_args.save_dir={work}", f"--trainer.default_root_dir={run}"]
    if semloc_main(args) != 0:
        raise SystemExit(f"training {recipe.name} failed")
    return sorted(run.glob("version_*/checkpoints/best-*.ckpt"))[-1]


def _write_masks(segmenter: str | Path, data: Path, out: Path) -> None:
    """Label maps of every image of ``data`` by the exported segmenter, as ``mask_dir``."""
    from PIL import Image

    model = load(segmenter)
    table = read_dataset(data)
    paths = table.df["path"].tolist()
    for start in range(0, len(paths), 32):
        chunk = paths[start : start + 32]
        for path, labels in zip(
            chunk, model.segment([table.resolve(p) for p in chunk]), strict=True
        ):
            target = mask_path(out, path)
            target.parent.mkdir(parents=True, exist_ok=True)
            write_with_atomic(target, lambda p, a=labels: Image.fromarray(a).save(p))


def home(name: str) -> Path:
    """Where the published bundle of model ``name`` lives in ``zoo/``."""
    if name in ROLES:
        return BUNDLES / LOCALIZER / "models" / ROLES[name]
    return BUNDLES / name


def _build_model(recipe: Recipe, work: Path, out: Path) -> None:
    checkpoint = _fit(recipe, work)
    if recipe.pca_dim:
        checkpoint = add_pca(checkpoint, work / "pca" / f"{recipe.name}.ckpt", recipe.pca_dim)
    export_checkpoint(checkpoint, out, name=recipe.name, dtype="float16")


def _measured(recipe: Recipe) -> dict[str, float]:
    model = load(home(recipe.name))
    if model.task == "segmentation":
        return {}
    data = _data(recipe.preset)
    return evaluate_model(model, data, "val") | evaluate_model(model, data, "test")


def _card(name: str, task: str, description: str, training: dict, metrics: dict) -> dict:
    folder = home(name)
    return {
        "name": name,
        "task": task,
        "description": description,
        "data": {
            "dataset": "SynthTown (procedural, embedded), seed 0; geographic splits",
            "generate": "semloc data synthtown --preset small --seed 0 "
            "--out runs/data/synthtown-small-seed0",
        },
        "training": training,
        "metrics": metrics,
        **bundle_fields(folder, "semloc zoo bundle, float16 weights"),
        "license": "Apache-2.0 (code and weights; SynthTown data is generated)",
    }


def _model_card(recipe: Recipe) -> dict:
    folder = home(recipe.name)
    echo = read_yaml(folder / "training.yaml", "training config echo")
    recorded = json.loads((folder / METRICS_FILE).read_text())
    steps = [f"semloc fit --config {recipe.config.relative_to(REPO)}"]
    if recipe.pca_dim:
        steps.append(f"semloc pca --ckpt BEST.ckpt --dim {recipe.pca_dim} --out PCA.ckpt")
    source = "PCA.ckpt" if recipe.pca_dim else "BEST.ckpt"
    steps.append(f"semloc export --ckpt {source} --dtype float16 --out BUNDLE")
    training = {
        "config": str(recipe.config.relative_to(REPO)),
        "steps": steps,
        "builder": "scripts/build_demo_zoo.py",
        "recorded_metrics": recorded.get("metrics", {}),
        "hyper_parameters": echo.get("model", {}),
        "data": echo.get("data", {}),
    }
    metrics = _measured(recipe) or recorded.get("metrics", {})
    card = _card(recipe.name, load(folder).task, recipe.description, training, metrics)
    if recipe.preset == "tiny":
        card["data"]["generate"] = card["data"]["generate"].replace("small", "tiny")
    return card


def _localizer_card() -> dict:
    folder = BUNDLES / LOCALIZER
    metrics = json.loads((folder / METRICS_FILE).read_text())
    spec = read_yaml(folder / "localizer.yaml", "localizer description")
    flat = {
        f"test/{method}/recall@{n}": round(v["recall@N"][str(n)], 4)
        for method, v in metrics.items()
        if isinstance(v, dict)
        for n in (1, 5, 10)
    }
    training = {
        "builder": "scripts/build_demo_zoo.py",
        "steps": [
            "semloc export --localizer --segmentation deeplab-synthtown-small "
            "--ld netvlad-ld-synthtown-small --sd netvlad-sd-synthtown-small "
            "--data runs/data/synthtown-small-seed0 --traversal overcast-reference --out BUNDLE"
        ],
        "fusion": spec["fusion"],
        "map": {k: spec["map"][k] for k in ("traversals", "count")},
    }
    description = (
        "Full localizer: deeplab-synthtown-small + netvlad-ld/-sd-synthtown-small, "
        "decision-level Hybrid-VL (Eq. 3.6, W chosen on the validation queries), prior map "
        "= SynthTown `small` overcast-reference (descriptor stores, flat faiss indexes, table)."
    )
    return _card(LOCALIZER, "localizer", description, training, flat)


def _write_samples(data: Path) -> None:
    """Three test-split query images at three places along the route, with their positions."""
    from semloc.data.datamodule import GeoDataModule

    table = GeoDataModule(str(data)).load_table()
    out = REPO_ZOO / "samples"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    records = []
    for i, traversal in enumerate(SAMPLES):
        rows = table.select(role="query", split="test", traversal=traversal).df
        row = rows.iloc[i * (len(rows) - 1) // (len(SAMPLES) - 1)]  # first, middle, last
        name = f"{traversal}-{int(row['frame']):06d}.png"
        shutil.copyfile(table.resolve(row["path"]), out / name)
        records.append({"file": name, "traversal": traversal, "lat": row["lat"], "lon": row["lon"]})
    write_json_atomic(out / "samples.json", records)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", default=None, help="(re)build only these")
    parser.add_argument(
        "--work", type=Path, default=Path("runs/zoo-build"), help="(configs/zoo expect this)"
    )
    args = parser.parse_args()
    os.chdir(REPO)  # the configs' paths are relative to the repository
    names = [r.name for r in RECIPES] + [LOCALIZER]
    wanted = set(args.only or names)
    unknown = wanted - set(names)
    if unknown:
        raise SystemExit(f"unknown model(s) {sorted(unknown)}; choose from {names}")

    def todo(name: str, out: Path) -> bool:
        return name in (args.only or []) or not (out / "SHA256SUMS").is_file()

    built = args.work / "bundles"  # the localizer's models, before it copies them in
    small, rebuilt, cards = _data("small"), False, set(wanted)
    for recipe in RECIPES:
        out = built / recipe.name if recipe.name in ROLES else home(recipe.name)
        if recipe.name in wanted and todo(recipe.name, out):
            if recipe.name == "netvlad-sd-synthtown-small":
                _write_masks(built / "deeplab-synthtown-small", small, args.work / "masks")
            _build_model(recipe, args.work, out)
            rebuilt |= recipe.name in ROLES
    if rebuilt or todo(LOCALIZER, BUNDLES / LOCALIZER):
        export_localizer(
            *(built / name for name in ROLES),
            small,
            BUNDLES / LOCALIZER,
            traversals=["overcast-reference"],
            name=LOCALIZER,
        )
        _write_samples(small)
        cards |= {LOCALIZER, *ROLES}  # their bundles live in the new localizer
    for recipe in RECIPES:
        if recipe.name in cards:
            write_yaml(CARDS_DIR / f"{recipe.name}.yaml", _model_card(recipe))
    if LOCALIZER in cards:
        write_yaml(CARDS_DIR / f"{LOCALIZER}.yaml", _localizer_card())
    total = sum(bundle_size(home(n)) for n in names if home(n).parent == BUNDLES)
    print(f"zoo: {len(names)} models, {total / 1e6:.2f} MB in {BUNDLES}")


if __name__ == "__main__":
    main()
