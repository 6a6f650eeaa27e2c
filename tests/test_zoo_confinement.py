"""Zoo bundles are confined and checked before use: no links out, no unlisted files,
description values in range and consistent with the weights, one image-size policy, and
localizing many images in bounded batches.

Real bundles only: copies of the demo bundles in zoo/, edited the way a corrupted
download or a hostile author would, with their checksums made to match again.
"""

from __future__ import annotations

import os
import re
import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml
from test_input_checks import _png_claiming

from semloc.cli import main
from semloc.errors import SemlocInputError
from semloc.zoo.bundle import SUMS_FILE, sha256_file, write_checksums
from semloc.zoo.cards import REPO_ZOO, find_card
from semloc.zoo.localizer import Localizer
from semloc.zoo.model import load
from semloc.zoo.preprocess import image_chunks

TINY = "netvlad-ld-synthtown-tiny"
LOCALIZER = "localizer-synthtown-small"
SAMPLES = sorted((REPO_ZOO / "samples").glob("*.png"))


def _copy(card: str, tmp_path: Path) -> Path:
    out = tmp_path / card
    shutil.copytree(find_card(card).bundle_folder(), out)
    return out


def _relist(bundle: Path, name: str) -> None:
    """Make ``SHA256SUMS`` list ``name`` with the checksum of whatever the path leads to."""
    sums = bundle / SUMS_FILE
    lines = [line for line in sums.read_text().splitlines() if not line.endswith(f"  {name}")]
    lines.append(f"{sha256_file(bundle / name)}  {name}")
    sums.write_text("".join(f"{line}\n" for line in lines))


def _edit(path: Path, dotted: str, value: Any) -> None:
    """Set field ``dotted`` of the YAML file ``path`` to ``value``."""
    spec = yaml.safe_load(path.read_text())
    *parents, last = dotted.split(".")
    node = spec
    for key in parents:
        node = node[key]
    node[last] = value
    path.write_text(yaml.safe_dump(spec, sort_keys=False))


def _error_of(path: Path, *needles: str) -> re.Pattern:
    """The pattern of a one-line error that starts with ``path`` and contains ``needles``."""
    return re.compile(".*".join([re.escape(f"{path}: "), *(re.escape(n) for n in needles)]))


# ---------------------------------------------------------------- confinement
def test_a_file_linked_out_of_the_bundle_is_refused_with_matching_checksums(tmp_path, capsys):
    bundle = _copy(LOCALIZER, tmp_path)
    thumbnails = bundle / "map" / "thumbnails.jpg"
    secret = tmp_path / "secret.txt"
    secret.write_text("root:x:0:0:root:/root:/bin/bash\n")
    thumbnails.unlink()
    thumbnails.symlink_to(secret)
    _relist(bundle, "map/thumbnails.jpg")  # every checksum matches what the paths lead to
    with pytest.raises(SemlocInputError, match=_error_of(thumbnails, "symbolic link", "secret")):
        Localizer.load(bundle)
    argv = ["localize", "--bundle", str(bundle), str(SAMPLES[0])]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(thumbnails) in err


def test_a_folder_linked_out_of_the_bundle_is_refused(tmp_path):
    bundle = _copy(LOCALIZER, tmp_path)
    ld = bundle / "models" / "ld"
    shutil.move(ld, tmp_path / "elsewhere")
    ld.symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    # the original SHA256SUMS still matches: the linked folder holds the same files
    with pytest.raises(SemlocInputError, match=_error_of(ld, "symbolic link")):
        Localizer.load(bundle)


def test_a_link_deep_inside_a_nested_bundle_is_refused_by_both_loaders(tmp_path):
    bundle = _copy(LOCALIZER, tmp_path)
    weights = bundle / "models" / "ld" / "weights.safetensors"
    shutil.move(weights, tmp_path / "weights.safetensors")
    weights.symlink_to(tmp_path / "weights.safetensors")
    for loader, folder in ((Localizer.load, bundle), (load, bundle / "models" / "ld")):
        with pytest.raises(SemlocInputError, match=_error_of(weights, "symbolic link")):
            loader(folder)


def test_links_are_refused_before_anything_is_read(tmp_path):
    bundle = _copy(TINY, tmp_path)
    (bundle / "extra").symlink_to("/etc/passwd")
    (bundle / SUMS_FILE).write_text("not a checksum list\n")  # would be refused if it were read
    with pytest.raises(SemlocInputError, match=_error_of(bundle / "extra", "symbolic link")):
        load(bundle)


def test_a_special_file_inside_a_bundle_is_refused(tmp_path):
    bundle = _copy(TINY, tmp_path)
    os.mkfifo(bundle / "pipe")
    with pytest.raises(SemlocInputError, match=_error_of(bundle / "pipe", "not a bundle")):
        load(bundle)


# --------------------------------------------------------------- listed files
def test_an_unlisted_file_is_refused_until_it_is_listed(tmp_path):
    bundle = _copy(TINY, tmp_path)
    stray = bundle / "notes" / "readme.txt"
    stray.parent.mkdir()
    stray.write_text("not part of the export")
    expected = _error_of(stray, f"not listed in {bundle / SUMS_FILE}")
    with pytest.raises(SemlocInputError, match=expected):
        load(bundle)
    write_checksums(bundle)  # listed (and checksummed): part of the bundle
    assert load(bundle).descriptor_dim == 768


def test_a_file_listed_only_by_a_nested_bundle_is_refused_by_the_enclosing_one(tmp_path):
    bundle = _copy(LOCALIZER, tmp_path)
    nested = bundle / "models" / "sd"
    (nested / "extra.bin").write_bytes(b"\0" * 16)
    with pytest.raises(SemlocInputError, match=_error_of(nested / "extra.bin", "not listed")):
        load(nested)
    write_checksums(nested)  # the nested bundle lists it, the localizer's SHA256SUMS does not
    assert load(nested).descriptor_dim == 256
    with pytest.raises(SemlocInputError, match=_error_of(nested / "extra.bin", "not listed")):
        Localizer.load(bundle)
    write_checksums(bundle)
    assert Localizer.load(bundle).models["sd"].descriptor_dim == 256


# ---------------------------------------------------------------- value ranges
@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("architecture.num_clusters", 1e9, "an integer in [1, 4096], got 1000000000.0"),
        ("architecture.num_clusters", 0, "an integer in [1, 4096], got 0"),
        ("architecture.normalize_input", "yes", "true or false, got 'yes'"),
        ("architecture.pca_dim", -1, "null or an integer in [1, 1048576], got -1"),
        ("input.image_size", [-120, 160], "each an integer in [16, 4096], got [-120, 160]"),
        ("input.image_size", [72], "a list of 2 values, each an integer in [16, 4096], got [72]"),
        ("input.modality", "depth", "one of 'rgb', 'segmentation', got 'depth'"),
        ("descriptor.dim", "768", "an integer >= 1, got '768'"),
        ("weights.sha256", "abc", "a lowercase hex sha256 digest, got 'abc'"),
    ],
)
def test_model_values_out_of_range_name_the_file_and_field(tmp_path, field, value, expected):
    bundle = _copy(TINY, tmp_path)
    _edit(bundle / "model.yaml", field, value)
    write_checksums(bundle)
    with pytest.raises(SemlocInputError, match=_error_of(bundle / "model.yaml", field, expected)):
        load(bundle)


def test_a_declared_descriptor_dim_the_network_does_not_output_is_refused(tmp_path):
    bundle = _copy(TINY, tmp_path)
    _edit(bundle / "model.yaml", "descriptor.dim", 999)
    write_checksums(bundle)
    expected = "descriptor.dim: expected 768 (the network's output), got 999"
    with pytest.raises(SemlocInputError, match=_error_of(bundle / "model.yaml", expected)):
        load(bundle)


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("fusion.k", "ten", "an integer >= 1, got 'ten'"),
        ("fusion.k", 0, "an integer >= 1, got 0"),
        ("fusion.k", 409, "an integer in [1, 408], got 409"),  # more than the map's rows
        ("fusion.w", "heavy", "a number in [0, 1], got 'heavy'"),
        ("fusion.w", 1.5, "a number in [0, 1], got 1.5"),
        ("fusion.method", "both", "one of 'decision', 'feature', got 'both'"),
        ("map.thumbnails.size", [48, 0], "2 values, each an integer in [1, 4096], got [48, 0]"),
    ],
)
def test_localizer_values_out_of_range_name_the_file_and_field(tmp_path, field, value, expected):
    bundle = _copy(LOCALIZER, tmp_path)
    _edit(bundle / "localizer.yaml", field, value)
    write_checksums(bundle)
    where = bundle / "localizer.yaml"
    with pytest.raises(SemlocInputError, match=_error_of(where, f"{field}: expected", expected)):
        Localizer.load(bundle)


# ------------------------------------------------------------ image-size policy
@pytest.mark.parametrize("card", ["deeplab-synthtown-small", "netvlad-sd-synthtown-small"])
@pytest.mark.parametrize("side", [9_000, 20_000])  # below / above PIL's own bomb limits
def test_every_model_refuses_an_image_above_the_pixel_cap_from_its_header(tmp_path, card, side):
    bomb = _png_claiming(tmp_path / "bomb.png", side, side)
    model = load(card)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no DecompressionBombWarning either
        with pytest.raises(SemlocInputError, match=_error_of(bomb, "64 Mpx")):
            model.describe(bomb)


def test_a_thumbnail_atlas_above_the_pixel_cap_is_refused(tmp_path):
    bundle = _copy(LOCALIZER, tmp_path)
    atlas = bundle / "map" / "thumbnails.jpg"
    _png_claiming(atlas, 20_000, 20_000)
    write_checksums(bundle)
    localizer = Localizer.load(bundle)
    with pytest.raises(SemlocInputError, match=_error_of(atlas, "64 Mpx")):
        localizer.thumbnail(0)


# ------------------------------------------------------------ bounded batches
def test_image_chunks_split_any_input_without_reading_it():
    sizes = [len(c) for c in image_chunks([Path(f"missing-{i}.png") for i in range(5)], 2)]
    assert sizes == [2, 2, 1]
    assert [len(c) for c in image_chunks(torch.zeros(5, 3, 4, 4), 2)] == [2, 2, 1]
    assert [len(c) for c in image_chunks(np.zeros((3, 4, 4, 3), np.uint8), 4)] == [3]
    assert list(image_chunks(SAMPLES[0], 2)) == [SAMPLES[0]]
    assert list(image_chunks(iter([]), 2)) == [[]]  # reaches image_arrays, which refuses it
    with pytest.raises(SemlocInputError, match="batch_size: expected an integer >= 1, got 0"):
        next(image_chunks(SAMPLES, 0))


def test_localize_many_in_batches_matches_one_image_at_a_time():
    localizer = Localizer.load(LOCALIZER)
    queries = [*SAMPLES, *SAMPLES[:2]]  # 5 images, batches of 2, 2 and 1
    many = localizer.localize_many(queries, k=3, batch_size=2)
    assert len(many) == len(queries)
    for query, found in zip(queries, many, strict=True):
        alone = localizer.localize(query, k=3)
        for method, matches in alone.candidates.items():
            assert [m.index for m in found.candidates[method]] == [m.index for m in matches]
            np.testing.assert_allclose(
                [m.distance for m in found.candidates[method]],
                [m.distance for m in matches],
                rtol=1e-4,
                atol=1e-5,
            )


def test_localize_many_reads_at_most_one_batch_of_images_ahead():
    localizer = Localizer.load(LOCALIZER)
    pulled = 0

    def paths() -> Iterator[Path]:
        nonlocal pulled
        for path in [*SAMPLES, *SAMPLES, SAMPLES[0]]:  # 7 images, batches of 3, 3 and 1
            pulled += 1
            yield path

    seen: dict[str, list[tuple[int, int]]] = {role: [] for role in localizer.models}
    for role, model in localizer.models.items():

        def spied(batch, role=role, run=model.run):  # the real forward, its calls recorded
            seen[role].append((len(batch), pulled))
            return run(batch)

        model.run = spied  # type: ignore[method-assign]
    results = localizer.localize_many(paths(), batch_size=3)
    assert len(results) == 7
    for role, calls in seen.items():
        assert [size for size, _ in calls] == [3, 3, 1], role
        # when batch i is described, no image beyond it has been taken from the generator
        assert [ahead for _, ahead in calls] == [3, 6, 7], role
