"""The scene's splat source: where ``<work>/splat/splat.ply`` comes from.

`scene_splat_path(config)` makes sure the run's splat exists and returns its path:

- ``config.splat`` set (a PLY path from the command line): that file, validated by loading
  it, re-saved in the standard layout;
- scene ``splat.kind: ply``: the scene's ``splat.path`` (relative to the scene folder), the same way;
- ``procedural``: `build_room_splat` of the scene spec (cached in ``<work>/procedural/``);
- ``capture`` (or any scene when ``config.capture`` names a capture folder):
  `airvla_synth.reconstruct.train.train_splat_from_capture` (COLMAP output -> training).

``config.splat`` wins over ``config.capture``, which wins over the scene's own kind.

Every output folder carries a ``stage.json`` stamp of its inputs (`artifacts.is_fresh`), so an
unchanged input is not rebuilt, and files are written atomically.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from airvla_synth.artifacts import file_digest, inputs_digest, is_fresh, staged_directory, write_stamp
from airvla_synth.errors import InputError
from airvla_synth.scene.spec import SceneSpec, load_scene
from airvla_synth.splats.gaussians import Gaussians

SPLAT_DIR = "splat"
SPLAT_NAME = "splat.ply"
PROCEDURAL_DIR = "procedural"


def _generator_digest() -> str:
    """Digest of the procedural generator's code: a changed generator rebuilds cached rooms."""
    from airvla_synth.splats import procedural

    return file_digest(Path(procedural.__file__))


def procedural_splat_path(config, spec: SceneSpec | None = None) -> Path:
    """``<work>/procedural/splat.ply``: the scene's procedural room, built once per spec and generator.

    This is the room for every scene kind (the capture simulation renders it too), whatever
    ``spec.splat.kind`` says.
    """
    from airvla_synth.splats.procedural import build_room_splat

    spec = spec or load_scene(config.scene)
    out_dir = config.work_path / PROCEDURAL_DIR
    digest = inputs_digest("procedural-v1", spec, _generator_digest())
    return _cached_splat(out_dir, digest, lambda: build_room_splat(spec), source="procedural", scene=spec.name)


def _cached_splat(out_dir: Path, digest: str, make, **stamp) -> Path:
    """``out_dir/splat.ply`` from ``make() -> Gaussians``, rebuilt only when ``digest`` changed."""
    from airvla_synth.splats.ply import save_ply

    ply = out_dir / SPLAT_NAME
    if is_fresh(out_dir, digest) and ply.is_file():
        return ply
    gaussians = make()
    with staged_directory(out_dir) as tmp:
        save_ply(gaussians, tmp / SPLAT_NAME)
        write_stamp(tmp, digest, gaussians=len(gaussians), **stamp)
    return ply


def _import_ply(src: Path, out_dir: Path, named_in: str | Path, field: str) -> Path:
    """Validate ``src`` by loading it and re-save it as ``out_dir/splat.ply`` (skipped when unchanged).

    ``named_in`` / ``field``: where the path was given (for the error when it does not exist)."""
    from airvla_synth.splats.ply import load_ply

    if not src.is_file():
        what = "splat PLY not found" if Path(named_in) == src else f"splat PLY {str(src)!r} not found"
        raise InputError(what, named_in, field)
    digest = inputs_digest("import-ply-v1", str(src.resolve()), file_digest(src))
    return _cached_splat(out_dir, digest, lambda: load_ply(src), source=str(src))


def scene_splat_path(config) -> Path:
    """Make sure ``<work>/splat/splat.ply`` exists for ``config``'s scene and return its path."""
    spec = load_scene(config.scene)
    out_dir = config.work_path / SPLAT_DIR
    if config.splat:
        src = Path(config.splat)
        return _import_ply(src, out_dir, src, "splat")
    kind = "capture" if config.capture else spec.splat.kind
    if kind == "ply":
        if not spec.splat.path:
            raise InputError("splat.kind is 'ply' but splat.path is empty", spec.path / "scene.yaml", "splat.path")
        return _import_ply(spec.resolve(spec.splat.path), out_dir, spec.path / "scene.yaml", "splat.path")
    if kind == "procedural":
        room = procedural_splat_path(config, spec)
        digest = inputs_digest("procedural-copy-v1", file_digest(room))
        ply = out_dir / SPLAT_NAME
        if is_fresh(out_dir, digest) and ply.is_file():
            return ply
        with staged_directory(out_dir) as tmp:
            shutil.copyfile(room, tmp / SPLAT_NAME)
            write_stamp(tmp, digest, source="procedural", scene=spec.name)
        return ply
    if kind == "capture":
        from airvla_synth.reconstruct.train import train_splat_from_capture

        return Path(train_splat_from_capture(config))
    raise InputError(f"unknown splat kind {kind!r}", spec.path / "scene.yaml", "splat.kind")


def load_scene_splat(config) -> Gaussians:
    """The run's scene splat (`scene_splat_path`, loaded)."""
    from airvla_synth.splats.ply import load_ply

    return load_ply(scene_splat_path(config))


def load_procedural_splat(config) -> Gaussians:
    """The scene's procedural room (`procedural_splat_path`, loaded)."""
    from airvla_synth.splats.ply import load_ply

    return load_ply(procedural_splat_path(config))
