"""Seeded procedural rooms: walls, floor, ceiling, furniture-like primitives and trimesh meshes.

Two steps, so a scene is data before it is a Mitsuba object: `describe_room(seed)` draws a
JSON-serialisable description (stored as `Frame.scene` for provenance and re-rendered exactly by
the transient path), and `build_scene(description)` turns it into a Mitsuba scene. Units are
metres; rooms are 3–8 m wide and deep and 2.4–3.5 m high, and one object is often placed close to
the camera, so depths span ≈0.5–8 m (all three sensor profiles see something). Materials include
dark diffuse (albedo < 0.05), mirrors (smooth conductors), glass (dielectrics) and rough metal, so
every specific-region class of DEPTHOR++ §III-B occurs. Diffuse surfaces are as bright as real
interiors' (`REFLECTANCE`: ceilings 0.7–0.9, walls 0.4–0.8, floors 0.1–0.4, furniture 0.2–0.7).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["GENERATOR", "REFLECTANCE", "build_scene", "describe_room"]

GENERATOR = "dtofsim.renderers.procedural/2"
"""Version tag stored in every description; bump when the drawing changes meaning.
/2: diffuse reflectances drawn from those of real interiors (`REFLECTANCE`)."""

_MATERIAL_P = {"diffuse": 0.52, "dark": 0.14, "mirror": 0.12, "glass": 0.12, "glossy": 0.10}
_SHAPES = ("box", "box", "sphere", "cylinder", "table", "icosphere", "capsule", "torus", "cone")

REFLECTANCE = {"ceiling": (0.7, 0.9), "wall": (0.4, 0.8), "floor": (0.1, 0.4), "object": (0.2, 0.7)}
"""Diffuse reflectance ranges of real interiors, drawn uniformly per surface (the mean of its RGB
albedo): lighting-design guidance gives ceilings 0.7–0.9, walls 0.5–0.8, floors 0.2–0.4 and
furniture 0.2–0.7 (EN 12464-1:2011 §4.2; DGUV/BGI 650 for screen workplaces; the ASHRAE/IES
Advanced Energy Design Guides assume 0.8 / 0.5 / 0.2 and 0.3 for warehouse walls), widened to 0.4
for walls and 0.1 for floors to keep darker paint, wood and carpet (README, "Scenes"). Visible-light
figures: at the 850–940 nm of dToF lasers, paints and wood reflect about as much or more."""


def _material(rng: np.random.Generator, kind: str | None = None, surface: str = "object") -> dict[str, Any]:
    kind = kind or str(rng.choice(list(_MATERIAL_P), p=list(_MATERIAL_P.values())))
    if kind == "diffuse":
        lo, hi = REFLECTANCE[surface]
        tint = rng.uniform(0.75, 1.25, size=3)
        rgb = np.clip(rng.uniform(lo, hi) * tint / tint.mean(), 0.02, 0.95)  # mean(rgb) = the drawn reflectance
        return {"kind": "diffuse", "rgb": np.round(rgb, 4).tolist()}
    if kind == "dark":
        return {"kind": "dark", "rgb": np.round(rng.uniform(0.008, 0.04, size=3), 4).tolist()}
    if kind == "mirror":
        return {"kind": "mirror"}
    if kind == "glass":
        return {"kind": "glass", "ior": round(float(rng.uniform(1.45, 1.6)), 4)}
    return {"kind": "glossy", "alpha": round(float(rng.uniform(0.08, 0.3)), 4)}


def _r(x: Any) -> Any:
    return np.round(np.asarray(x, dtype=np.float64), 4).tolist()


def describe_room(seed: int) -> dict[str, Any]:
    """A room description drawn from `np.random.default_rng(SeedSequence([seed]))`."""
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed)]))
    w, d, h = rng.uniform(3.0, 8.0), rng.uniform(3.0, 8.0), rng.uniform(2.4, 3.5)

    # Camera first, so furniture can keep clear of it.
    cam = np.array([rng.uniform(0.5, w - 0.5), rng.uniform(0.8, 1.9), rng.uniform(0.5, d - 0.5)])
    # Look roughly towards the room's centre (±70°) so the furniture is usually in view.
    to_centre = np.array([w / 2, d / 2]) - cam[[0, 2]]
    yaw = math.atan2(to_centre[0], to_centre[1]) + rng.uniform(-1.2, 1.2)
    pitch = rng.uniform(-0.35, 0.2)
    forward = np.array([math.cos(pitch) * math.sin(yaw), math.sin(pitch), math.cos(pitch) * math.cos(yaw)])
    camera = {"origin_m": _r(cam), "target_m": _r(cam + forward), "up": [0.0, 1.0, 0.0],
              "x_fov_deg": round(float(rng.uniform(55.0, 75.0)), 3)}

    surfaces = []
    for name in ("floor", "ceiling", "wall_x0", "wall_x1", "wall_z0", "wall_z1"):
        kind = "dark" if rng.random() < 0.08 else "diffuse"
        surfaces.append({"name": name, "material": _material(rng, kind, name.split("_")[0])})

    objects: list[dict[str, Any]] = []

    def place(center_xz: np.ndarray, radius: float) -> bool:
        if np.linalg.norm(center_xz - cam[[0, 2]]) < radius + 0.45:
            return False
        return all(np.linalg.norm(center_xz - np.array(o["center_m"])[[0, 2]]) > radius + o["radius_m"]
                   for o in objects if o["shape"] != "panel")

    n_objects = int(rng.integers(4, 11))
    for i in range(n_objects):
        shape = str(rng.choice(_SHAPES))
        size = rng.uniform([0.3, 0.3, 0.3], [1.4, 1.6, 1.0])
        near = i == 0 and rng.random() < 0.6  # something small 0.5–1.5 m in front of the camera
        if shape == "table":
            size = np.array([rng.uniform(0.8, 1.8), rng.uniform(0.65, 0.8), rng.uniform(0.6, 1.0)])
        elif near:
            size = rng.uniform([0.15, 0.3, 0.15], [0.4, 1.2, 0.4])
        radius = float(np.hypot(size[0], size[2]) / 2)
        for _ in range(30):
            if near:
                dist = rng.uniform(0.5 + radius, 1.5 + radius)
                side = yaw + rng.uniform(-0.4, 0.4)
                c = cam[[0, 2]] + dist * np.array([math.sin(side), math.cos(side)])
            else:
                c = rng.uniform([radius + 0.05, radius + 0.05], [w - radius - 0.05, d - radius - 0.05])
            inside = radius + 0.05 <= c[0] <= w - radius - 0.05 and radius + 0.05 <= c[1] <= d - radius - 0.05
            if inside and place(c, radius):
                break
        else:
            continue
        y = size[1] / 2 if shape not in ("sphere", "icosphere") else float(rng.uniform(size[1] / 2, 1.6))
        objects.append({
            "name": f"obj{i:02d}_{shape}", "shape": shape, "center_m": _r([c[0], y, c[1]]),
            "size_m": _r(size), "yaw_deg": round(float(rng.uniform(0, 360)), 3), "radius_m": round(radius, 4),
            "material": _material(rng),
        })

    # Wall panels: a mirror or a glass pane hung on a wall, often.
    for kind in ("mirror", "glass"):
        if rng.random() < 0.55:
            wall = int(rng.integers(4))
            pw, ph = rng.uniform(0.5, 1.6), rng.uniform(0.5, 1.4)
            along = rng.uniform(pw / 2 + 0.1, (w if wall < 2 else d) - pw / 2 - 0.1)
            yc = rng.uniform(ph / 2 + 0.3, h - ph / 2 - 0.1)
            off = 0.02 if kind == "mirror" else 0.25
            pos = {0: [along, yc, off], 1: [along, yc, d - off], 2: [off, yc, along], 3: [w - off, yc, along]}[wall]
            objects.append({"name": f"panel_{kind}", "shape": "panel", "center_m": _r(pos),
                            "size_m": _r([pw, ph, 0.01]), "wall": wall, "radius_m": 0.0,
                            "material": _material(rng, kind)})

    lights = []
    for j in range(int(rng.integers(1, 4))):
        if j == 0 or rng.random() < 0.5:  # at least one ceiling panel
            lights.append({"name": f"light{j}", "kind": "area",
                           "center_m": _r([rng.uniform(0.5, w - 0.5), h - 0.01, rng.uniform(0.5, d - 0.5)]),
                           "size_m": _r(rng.uniform(0.5, 1.4, size=2)),
                           "radiance": _r(rng.uniform(6.0, 16.0) * rng.uniform(0.85, 1.0, size=3))})
        else:
            lights.append({"name": f"light{j}", "kind": "point",
                           "center_m": _r([rng.uniform(0.3, w - 0.3), rng.uniform(1.5, h - 0.2), rng.uniform(0.3, d - 0.3)]),
                           "intensity": _r(rng.uniform(4.0, 16.0) * rng.uniform(0.85, 1.0, size=3))})

    return {"kind": "procedural", "generator": GENERATOR, "seed": int(seed), "units_to_m": 1.0,
            "room_m": _r([w, h, d]), "camera": camera, "surfaces": surfaces, "objects": objects,
            "lights": lights}


# ---------------------------------------------------------------------------------------------
# Building a Mitsuba scene from a description


def _bsdf(mat: dict[str, Any], specular_alpha: float | None = None) -> dict[str, Any]:
    kind = mat["kind"]
    if specular_alpha is not None and kind == "mirror":
        return {"type": "twosided", "b": {"type": "roughconductor", "material": "none", "alpha": float(specular_alpha)}}
    if specular_alpha is not None and kind == "glass":
        return {"type": "roughdielectric", "int_ior": _ior(mat), "ext_ior": 1.0, "alpha": float(specular_alpha)}
    if kind in ("diffuse", "dark"):
        return {"type": "twosided", "b": {"type": "diffuse", "reflectance": {"type": "rgb", "value": mat["rgb"]}}}
    if kind == "mirror":
        return {"type": "twosided", "b": {"type": "conductor", "material": "none"}}
    if kind == "glass":
        return {"type": "dielectric", "int_ior": _ior(mat), "ext_ior": 1.0}
    if kind == "glossy":
        return {"type": "twosided", "b": {"type": "roughconductor", "material": "Al", "alpha": float(mat["alpha"])}}
    raise ValueError(f"scene description: unknown material kind {kind!r}")


_GLASS_IORS = (1.45, 1.5, 1.55, 1.6)
"""The refractive indices glass is rendered with: a dielectric's index is a constant inside the
compiled kernel, so the description's index (drawn in [1.45, 1.6]) is rendered at the nearest of
these four (normal-incidence reflectance 3.4–5.3 %, off by ≤ 0.3 points) and every room carries
all four (see `build_scene`)."""


def _ior(mat: dict[str, Any]) -> float:
    return min(_GLASS_IORS, key=lambda n: abs(n - float(mat["ior"])))


def _trimesh_of(obj: dict[str, Any]):
    """Furniture-like meshes built with trimesh, in object space (y up, centred on the origin)."""
    import trimesh

    sx, sy, sz = obj["size_m"]
    shape = obj["shape"]
    if shape == "table":  # a top and four legs
        top_t = 0.05
        parts = [trimesh.creation.box(extents=[sx, top_t, sz], transform=trimesh.transformations.translation_matrix([0, sy / 2 - top_t / 2, 0]))]
        for ix in (-1, 1):
            for iz in (-1, 1):
                leg = trimesh.creation.box(
                    extents=[0.05, sy - top_t, 0.05],
                    transform=trimesh.transformations.translation_matrix([ix * (sx / 2 - 0.06), -top_t / 2, iz * (sz / 2 - 0.06)]))
                parts.append(leg)
        return trimesh.util.concatenate(parts)
    if shape == "icosphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
        m.apply_scale([sx, sy, sz])
        return m
    if shape == "capsule":
        r = min(sx, sz) / 2
        m = trimesh.creation.capsule(height=max(sy - 2 * r, 0.01), radius=r, count=[16, 16])
        m.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0]))
        return m
    if shape == "torus":
        m = trimesh.creation.torus(major_radius=sx / 2 * 0.7, minor_radius=sx / 2 * 0.3, major_sections=32, minor_sections=16)
        m.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0]))
        m.apply_translation([0, -m.bounds[0][1] - sy / 2, 0])
        return m
    if shape == "cone":
        m = trimesh.creation.cone(radius=min(sx, sz) / 2, height=sy, sections=32)
        m.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0]))
        m.apply_translation([0, -sy / 2, 0])
        return m
    raise ValueError(f"scene description: unknown mesh shape {shape!r}")


def _mi_mesh(mi: Any, name: str, tm: Any, to_world: np.ndarray, bsdf: Any, emitter: Any = None) -> Any:
    """A Mitsuba mesh from trimesh arrays (scalar variants need Dr.Jit's scalar dynamic arrays)."""
    import drjit as dr

    v = np.asarray(tm.vertices, dtype=np.float64)
    v = (v @ to_world[:3, :3].T + to_world[:3, 3]).astype(np.float32)
    f = np.asarray(tm.faces, dtype=np.uint32)
    props = mi.Properties()
    props["bsdf"] = bsdf
    if emitter is not None:
        props["emitter"] = emitter
    mesh = mi.Mesh(name, len(v), len(f), props=props)
    params = mi.traverse(mesh)
    if mi.variant().startswith("scalar"):
        params["vertex_positions"] = dr.scalar.ArrayXf(v.ravel())
        params["faces"] = dr.scalar.ArrayXu(f.ravel())
    else:
        params["vertex_positions"] = mi.Float(v.ravel())
        params["faces"] = mi.UInt32(f.ravel())
    params.update()
    return mesh


def _yaw(deg: float) -> np.ndarray:
    a = math.radians(deg)
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = math.cos(a), math.sin(a), -math.sin(a), math.cos(a)
    return m


def _trs(center, scale, yaw_deg: float = 0.0) -> np.ndarray:
    m = _yaw(yaw_deg) @ np.diag([*scale, 1.0])
    m[:3, 3] = center
    return m


# The kernel Dr.Jit compiles for a render depends on the scene's *structure* (how many shapes of
# each type, in which order, how many BSDFs of each type, which emitters; constants such as a
# dielectric's index), not on positions, sizes or colours, which live in buffers. Procedural rooms
# differ in structure, so without care every room compiles new kernels (measured: 0.15–0.4 s per
# frame at 160×120, 2–4× the render itself). `build_scene` therefore lays rooms out in a few
# canonical structures: shapes grouped by type in a fixed order, each group and each BSDF type
# padded with parked copies to a fixed count (a small tier that holds ≥ 99 % of rooms, else the
# most `describe_room` can draw), parked emitters with zero power and zero sampling weight, and
# glass rendered at one of four indices, all four present in every room. Parked shapes sit far
# below the closed room, so no ray reaches them; zero-weight emitters are never sampled. Padding
# costs tracing time per instance, hence the small first tier. `tests/test_renderers.py` checks
# that rooms share their kernels.
_MAX_OBJECTS = 10  # describe_room: 4–10 objects, ≤ 2 wall panels, 1–3 lights (the first an area light)
_SHAPE_TIERS = {  # shape group → (first tier, most possible)
    "rectangle": (8, 8), "cube": (4, _MAX_OBJECTS), "sphere": (3, _MAX_OBJECTS), "cylinder": (3, _MAX_OBJECTS),
    "disk": (3, _MAX_OBJECTS), "mesh": (7, _MAX_OBJECTS), "area_light": (3, 3),
}
_BSDF_TIERS = {  # BSDF kind → (first tier, most possible); a cylinder brings two shapes
    "diffuse": (16, 6 + 2 * _MAX_OBJECTS), "mirror": (4, 2 * _MAX_OBJECTS + 1),
    "glass": (5, 2 * _MAX_OBJECTS + 1), "glossy": (3, 2 * _MAX_OBJECTS),
}
_POINT_LIGHT_SLOTS = 2


def _tier(n: int, tiers: tuple[int, int]) -> int:
    return tiers[0] if n <= tiers[0] else tiers[1]


_PARK_Y = -1000.0  # parked shapes: far below the floor


def _bsdf_kind(mat: dict[str, Any]) -> str:
    return "diffuse" if mat["kind"] in ("diffuse", "dark") else str(mat["kind"])


def _parked(mi: Any, group: str, i: int, bsdf: dict[str, Any]) -> Any:
    """A tiny shape of `group` far outside the room (never hit), carrying `bsdf`."""
    T = mi.ScalarTransform4f
    c = np.array([float(i), _PARK_Y - i, 0.0])
    small = _trs(c, [1e-3] * 3)
    if group in ("rectangle", "cube", "disk"):
        return {"type": group, "to_world": T(small.tolist()), "bsdf": bsdf}
    if group == "sphere":
        return {"type": "sphere", "center": c.tolist(), "radius": 1e-3, "bsdf": bsdf}
    if group == "cylinder":
        return {"type": "cylinder", "p0": c.tolist(), "p1": (c + [0, 1e-3, 0]).tolist(), "radius": 1e-3, "bsdf": bsdf}
    if group == "mesh":
        import trimesh

        return _mi_mesh(mi, f"parked_mesh{i}", trimesh.creation.box(extents=[1e-3] * 3), _trs(c, [1, 1, 1]),
                        mi.load_dict(bsdf))
    if group == "area_light":
        return _area_light(mi, f"parked_light{i}", small, [0.0, 0.0, 0.0], sampling_weight=0.0)
    raise ValueError(group)


def _area_light(mi: Any, name: str, to_world: np.ndarray, radiance: Any, sampling_weight: float = 1.0) -> Any:
    """A rectangular area light (Mitsuba's unit rectangle under `to_world`) as a two-triangle mesh:
    a `rectangle` shape's transform is baked into the emitter-sampling code as a constant, a
    mesh's vertices are a buffer, so every room shares one kernel."""
    import trimesh

    quad = trimesh.Trimesh(vertices=[[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], faces=[[0, 1, 2], [0, 2, 3]],
                           process=False)
    emitter = mi.load_dict({"type": "area", "radiance": {"type": "rgb", "value": list(radiance)},
                            "sampling_weight": float(sampling_weight)})
    bsdf = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.8}})
    return _mi_mesh(mi, name, quad, np.asarray(to_world, dtype=np.float64), bsdf, emitter)


def build_scene(desc: dict[str, Any], *, lights: bool = True, extra: dict[str, Any] | None = None,
                specular_alpha: float | None = None) -> Any:
    """The Mitsuba scene of a `describe_room` description (current variant).

    `lights=False` leaves out the room's lights (the transient path adds its own emitter at the
    sensor, and room light must not land in the time histogram). No sensor is included: callers
    pass one to `mi.render`. `extra` entries are added to the scene dictionary as they are;
    `specular_alpha` makes mirrors and glass slightly rough (the transient path, see `transient`).
    Rooms share a few canonical structures (see the note above `_SHAPE_TIERS`), so a handful of
    compiled kernels renders them all.
    """
    import mitsuba as mi

    if desc.get("kind") != "procedural":
        raise ValueError(f"scene description: kind {desc.get('kind')!r} is not 'procedural'")
    w, h, d = desc["room_m"]
    T = mi.ScalarTransform4f
    groups: dict[str, list[tuple[str, Any]]] = {g: [] for g in _SHAPE_TIERS}
    kinds = dict.fromkeys(_BSDF_TIERS, 0)

    mats: list[dict[str, Any]] = []

    def add(group: str, name: str, entry: Any, mat: dict[str, Any]) -> None:
        groups[group].append((name, entry))
        kinds[_bsdf_kind(mat)] += 1
        mats.append(mat)

    # Rectangles span [-1, 1]² in their local xy plane; (u, v) are chosen so the normal faces in.
    ex, ey, ez = np.eye(3)
    rect = {
        "floor": ([w / 2, 0, d / 2], ex * w / 2, -ez * d / 2),
        "ceiling": ([w / 2, h, d / 2], ex * w / 2, ez * d / 2),
        "wall_z0": ([w / 2, h / 2, 0], ex * w / 2, ey * h / 2),
        "wall_z1": ([w / 2, h / 2, d], -ex * w / 2, ey * h / 2),
        "wall_x0": ([0, h / 2, d / 2], -ez * d / 2, ey * h / 2),
        "wall_x1": ([w, h / 2, d / 2], ez * d / 2, ey * h / 2),
    }
    for s in desc["surfaces"]:
        add("rectangle", s["name"], {"type": "rectangle", "to_world": T(_frame(*rect[s["name"]]).tolist()),
                                     "bsdf": _bsdf(s["material"], specular_alpha)}, s["material"])

    for o in desc["objects"]:
        c, size, shape, mat = np.asarray(o["center_m"]), np.asarray(o["size_m"]), o["shape"], o["material"]
        bsdf = _bsdf(mat, specular_alpha)
        if shape == "box":
            add("cube", o["name"], {"type": "cube", "to_world": T(_trs(c, size / 2, o["yaw_deg"]).tolist()),
                                    "bsdf": bsdf}, mat)
        elif shape == "sphere":
            add("sphere", o["name"], {"type": "sphere", "center": c.tolist(), "radius": float(size.min() / 2),
                                      "bsdf": bsdf}, mat)
        elif shape == "cylinder":
            r = float(min(size[0], size[2]) / 2)
            add("cylinder", o["name"], {"type": "cylinder", "p0": [c[0], 0.0, c[2]], "p1": [c[0], float(size[1]), c[2]],
                                        "radius": r, "bsdf": bsdf}, mat)
            add("disk", o["name"] + "_cap", {"type": "disk", "bsdf": bsdf,
                                             "to_world": T(_frame([c[0], size[1], c[2]], ex * r, -ez * r).tolist())}, mat)
        elif shape == "panel":
            u = {0: ex, 1: -ex, 2: -ez, 3: ez}[int(o["wall"])]
            add("rectangle", o["name"], {"type": "rectangle", "bsdf": bsdf,
                                         "to_world": T(_frame(c, u * size[0] / 2, ey * size[1] / 2).tolist())}, mat)
        else:
            tm = _trimesh_of(o)
            add("mesh", o["name"], _mi_mesh(mi, o["name"], tm, _trs(c, [1, 1, 1], o["yaw_deg"]), mi.load_dict(bsdf)), mat)

    points: list[tuple[str, Any]] = []
    if lights:
        for li in desc["lights"]:
            if li["kind"] == "area":
                sx, sz = li["size_m"]
                m = _frame(li["center_m"], ex * sx / 2, ez * sz / 2)  # normal faces down
                groups["area_light"].append((li["name"], _area_light(mi, li["name"], m, li["radiance"])))
            else:  # placed by to_world: a `position` would be baked into the kernel as a constant
                points.append((li["name"], {"type": "point", "to_world": T(_trs(li["center_m"], [1, 1, 1]).tolist()),
                                            "intensity": {"type": "rgb", "value": li["intensity"]}}))

    # Canonical counts (tiers), then spare BSDFs, one per parked shape, so rooms hold the same BSDF
    # types in the same counts, and glass of every index in _GLASS_IORS (a kernel constant).
    slots = {g: _tier(len(groups[g]), t) for g, t in _SHAPE_TIERS.items()}
    bsdf_slots = {k: _tier(kinds[k], t) for k, t in _BSDF_TIERS.items()}
    used_iors = {_ior(m) for m in mats if m["kind"] == "glass"}
    bsdf_slots["glass"] += len(_GLASS_IORS)  # room for every index, however many the room uses
    shapes_total = sum(n for g, n in slots.items() if g != "area_light")
    bsdf_total = sum(bsdf_slots.values())
    slots["rectangle"] += max(0, bsdf_total - shapes_total)  # spare BSDFs need shapes to sit on
    bsdf_slots["diffuse"] += max(0, shapes_total - bsdf_total)  # parked shapes need BSDFs
    fixed: dict[str, dict[str, Any]] = {"diffuse": {"kind": "diffuse", "rgb": [0.5, 0.5, 0.5]}, "mirror": {"kind": "mirror"},
             "glossy": {"kind": "glossy", "alpha": 0.2}}
    spare: list[dict[str, Any]] = [fixed[k] for k in fixed for _ in range(bsdf_slots[k] - kinds[k])]
    spare += [{"kind": "glass", "ior": n} for n in _GLASS_IORS if n not in used_iors]
    spare += [{"kind": "glass", "ior": 1.5}] * (bsdf_slots["glass"] - kinds["glass"] - len(_GLASS_IORS) + len(used_iors))
    scene: dict[str, Any] = {"type": "scene"}
    for group, n_slots in slots.items():
        scene.update(groups[group])
        for i in range(len(groups[group]), n_slots):
            bsdf = {} if group == "area_light" else _bsdf(spare.pop(), specular_alpha)
            scene[f"parked_{group}{i}"] = _parked(mi, group, i, bsdf)
    if spare:  # the counting above is inconsistent
        raise AssertionError(f"build_scene: {len(spare)} spare BSDFs without a parked shape")
    if lights:
        scene.update(points)
        for i in range(len(points), _POINT_LIGHT_SLOTS):
            scene[f"parked_point{i}"] = {"type": "point", "to_world": T(_trs([float(i), _PARK_Y, 0.0], [1, 1, 1]).tolist()),
                                         "intensity": {"type": "rgb", "value": 0.0}, "sampling_weight": 0.0}
    scene.update(extra or {})
    # parallel=False, optimize=False: parallel loading and the merging of identical objects order
    # shapes and emitters differently from run to run,
    # which changes which light a random number picks (same image in expectation, other noise).
    return mi.load_dict(scene, parallel=False, optimize=False)


def _frame(center: Any, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Affine map of Mitsuba's unit rectangle/disk: local x → u, y → v, z → unit normal u×v."""
    n = np.cross(u, v)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = u, v, n / np.linalg.norm(n), center
    return m
