"""Render any Mitsuba 3 XML scene file into a Frame (`render_scene`).

Before loading, the XML is read with ElementTree: `<include>`s are inlined and every relative
`filename` is made absolute (searched in the scene's folder, the including file's folder and the
scene's `<path>` entries), so the scene loads from a string with nothing changed on disk. A file
that is referenced but missing is handled where that is harmless and said in the log: an
environment map becomes a `constant` emitter of the same `scale` (the dining room ships without its
`.exr`), a bitmap texture becomes a mid-grey constant; a missing mesh is an error naming both files.
The transient path reuses this with `drop_emitters=True` (the sensor's laser is the only light).

Units: Mitsuba scenes use their own units. `units_to_m` converts them to metres (depth, and the
transient time axis): 1.0 for the tutorials' Cornell box (metres); the mitsuba-data Cornell box
spans ≈556 units for a ≈0.56 m box, so pass `units_to_m=0.001` there.
"""

from __future__ import annotations

import logging
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dtofsim.frame import Frame
from dtofsim.generate.resources import DEFAULT_SPP

from .camera import Camera, camera_from_scene
from .frames import _check_size, frame_from_scene
from .variant import use_variant
from .views import sample_view

__all__ = ["PreparedXML", "load_scene_file", "prepare_xml", "render_scene"]

log = logging.getLogger(__name__)


@dataclass
class PreparedXML:
    """A scene file's XML with includes inlined and filenames absolute, plus what was replaced."""

    path: Path
    text: str
    replaced: list[str] = field(default_factory=list)
    dropped_emitters: int = 0


def _defaults(root: ET.Element) -> dict[str, str]:
    return {e.get("name", ""): e.get("value", "") for e in root.iter("default")}


def _subst(value: str, defaults: dict[str, str]) -> str:
    return re.sub(r"\$(\w+)", lambda m: defaults.get(m.group(1), m.group(0)), value)


def _resolve(name: str, dirs: list[Path]) -> Path | None:
    p = Path(name)
    if p.is_absolute():
        return p if p.exists() else None
    for d in dirs:
        if (d / p).exists():
            return (d / p).resolve()
    return None


def _inline(root: ET.Element, here: Path, dirs: list[Path], scene_file: Path, depth: int = 0) -> None:
    # Mitsuba resolves an included file's filenames against the *main* scene's folder, so that
    # stays in the search list before the included file's own folder.
    """Replace `<include filename=…>` by the included scene's children, recursively."""
    if depth > 16:
        raise ValueError(f"{scene_file}: <include> nesting deeper than 16 (a cycle?)")
    for parent in list(root.iter()):
        for i, child in enumerate(list(parent)):
            if child.tag != "include":
                continue
            name = child.get("filename", "")
            target = _resolve(name, [here, *dirs])
            if target is None:
                raise FileNotFoundError(f"{scene_file}: <include filename={name!r}> not found in {[str(d) for d in [here, *dirs]]}")
            sub = ET.parse(target).getroot()
            for p in sub.iter("path"):
                dirs.append((target.parent / p.get("value", "")).resolve())
            _inline(sub, target.parent, dirs, scene_file, depth + 1)
            _absolutise(sub, [scene_file.resolve().parent, target.parent, *dirs], _defaults(sub), scene_file, [])
            parent.remove(child)
            for j, grand in enumerate(list(sub)):
                parent.insert(i + j, grand)


def _absolutise(root: ET.Element, dirs: list[Path], defaults: dict[str, str], scene_file: Path,
                replaced: list[str]) -> None:
    """Make `<string name="filename">` values absolute; replace missing env maps and textures."""
    parents = {c: p for p in root.iter() for c in p}
    for el in list(root.iter("string")):
        if el.get("name") != "filename" or el.get("abs") == "1":
            continue
        value = _subst(el.get("value", ""), defaults)
        owner = parents.get(el)
        found = _resolve(value, dirs)
        if found is not None:
            el.set("value", str(found))
            el.set("abs", "1")
            continue
        if owner is not None and owner.tag == "emitter" and owner.get("type") == "envmap":
            scale = next((c.get("value") for c in owner if c.get("name") == "scale"), "1")
            keep = {k: v for k, v in owner.attrib.items() if k == "id"}
            owner.clear()
            owner.attrib.update({"type": "constant", **keep})
            ET.SubElement(owner, "rgb", {"name": "radiance", "value": str(scale)})
            msg = f"environment map {value!r} is missing: replaced by a constant emitter of radiance {scale}"
        elif owner is not None and owner.tag == "texture" and owner.get("type") == "bitmap":
            keep = {k: v for k, v in owner.attrib.items() if k in ("name", "id")}
            owner.clear()
            owner.tag = "rgb"
            owner.attrib.update({**keep, "value": "0.5"})
            if "id" in keep:  # <rgb> cannot carry an id; wrap it in a uniform texture
                owner.tag, owner.attrib = "texture", {**keep, "type": "uniform"}
                ET.SubElement(owner, "float", {"name": "value", "value": "0.5"})
            msg = f"texture {value!r} is missing: replaced by a constant 0.5"
        else:
            where = owner.tag if owner is not None else "?"
            raise FileNotFoundError(f"{scene_file}: file {value!r} referenced by <{where}> not found in {[str(d) for d in dirs]}")
        log.warning("%s: %s", scene_file.name, msg)
        replaced.append(msg)


def _drop_emitters(root: ET.Element) -> int:
    ids, n = set(), 0
    for parent in list(root.iter()):
        for child in list(parent):
            if child.tag == "emitter":
                if child.get("id"):
                    ids.add(child.get("id"))
                parent.remove(child)
                n += 1
    for parent in list(root.iter()):
        for child in list(parent):
            if child.tag == "ref" and child.get("id") in ids:
                parent.remove(child)
    return n


def _roughen(root: ET.Element, alpha: float) -> None:
    """Smooth conductors/dielectrics → rough ones of roughness `alpha` (the transient path's fix
    for caustic paths through a delta mirror towards a delta laser; see `transient`)."""
    for el in root.iter("bsdf"):
        if el.get("type") in ("conductor", "dielectric"):
            el.set("type", "rough" + el.get("type", ""))
            for child in [c for c in el if c.get("name") == "alpha"]:
                el.remove(child)
            ET.SubElement(el, "float", {"name": "alpha", "value": repr(float(alpha))})


def prepare_xml(path: str | Path, *, drop_emitters: bool = False, extra_xml: str = "",
                specular_alpha: float | None = None) -> PreparedXML:
    """Read a scene file into self-contained XML text (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scene file {path} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{path}: not a readable XML scene ({exc})") from exc
    if root.tag != "scene":
        raise ValueError(f"{path}: root element is <{root.tag}>, expected <scene>")
    here = path.resolve().parent
    dirs = [(here / p.get("value", "")).resolve() for p in root.iter("path")]
    _inline(root, here, dirs, path)
    for parent in list(root.iter()):
        for child in list(parent):
            if child.tag == "path":
                parent.remove(child)
    replaced: list[str] = []
    _absolutise(root, [here, *dirs], _defaults(root), path, replaced)
    for el in root.iter("string"):
        el.attrib.pop("abs", None)
    dropped = _drop_emitters(root) if drop_emitters else 0
    if extra_xml:
        root.append(ET.fromstring(extra_xml))
    if specular_alpha is not None:
        _roughen(root, specular_alpha)
    return PreparedXML(path=path.resolve(), text=ET.tostring(root, encoding="unicode"), replaced=replaced,
                       dropped_emitters=dropped)


def load_scene_file(path: str | Path, *, drop_emitters: bool = False, extra_xml: str = "",
                    specular_alpha: float | None = None) -> tuple[Any, PreparedXML]:
    """Load a scene file with the current Mitsuba variant; returns (scene, prepared XML).

    `extra_xml`: one element appended to the scene (the transient path's laser)."""
    import mitsuba as mi

    prepared = prepare_xml(path, drop_emitters=drop_emitters, extra_xml=extra_xml, specular_alpha=specular_alpha)
    try:
        scene = mi.load_string(prepared.text, parallel=False, optimize=False)  # fixed shape/emitter order: same noise every run
    except Exception as exc:  # Mitsuba raises RuntimeError/Exception with the parser's message
        raise ValueError(f"{path}: Mitsuba could not load the scene ({mi.variant()}): {exc}") from exc
    if not scene.shapes():
        raise ValueError(f"{path}: the scene has no shapes: nothing for the camera to see or the sensor to measure")
    return scene, prepared


def render_scene(path: str | Path, width: int = 640, height: int = 480, spp: int = DEFAULT_SPP, *,
                 seed: int = 0, units_to_m: float = 1.0, max_depth: int = 8, sensor_index: int = 0,
                 variant: str | None = None, views: str = "fixed", view_seed: int = 0) -> Frame:
    """A Frame of a Mitsuba 3 XML scene at `width`×`height` pixels, seen by its own camera
    (`views="fixed"`) or by a pose drawn from `view_seed` (`"jitter"`, `"random"`: `views.sample_view`).

    `units_to_m` scales the scene's units to metres (see the module docstring). The horizontal
    field of view and the clip planes of the scene's camera are kept; so is its pose when fixed.
    """
    _check_size(width, height, spp, seed)
    if not (isinstance(units_to_m, int | float) and math.isfinite(units_to_m) and units_to_m > 0):
        raise ValueError(f"units_to_m must be a positive finite number, got {units_to_m!r}")
    use_variant(variant)
    scene, prepared = load_scene_file(path)
    camera: Camera = camera_from_scene(scene, width, height, sensor_index=sensor_index)
    camera = sample_view(scene, camera, views, view_seed, where=str(path))
    desc = {"kind": "file", "path": str(prepared.path), "units_to_m": float(units_to_m),
            "sensor_index": int(sensor_index), "replaced": prepared.replaced}
    if views != "fixed":
        desc.update(views=views, view_seed=int(view_seed))
    return frame_from_scene(scene, camera, spp=spp, seed=seed, units_to_m=units_to_m,
                            source=f"mitsuba:{prepared.path}", description=desc, max_depth=max_depth)
