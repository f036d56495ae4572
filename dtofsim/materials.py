"""Per-pixel material classes that drive the specific-region anomalies (DEPTHOR++ §III-B).

Renderers derive them from the BSDF of the hit shape; dataset adapters from semantic labels or
mirror masks. The codes are stored in shards (`material`, uint8), so they never change meaning.
"""

from __future__ import annotations

MATERIALS: dict[str, int] = {
    "unknown": 0,
    "diffuse": 1,
    "dark": 2,  # diffuse with albedo < 0.05: photon-starved, returns drop out
    "mirror": 3,  # specular conductor: multipath, the return comes from the reflected scene
    "transparent": 4,  # glass / dielectric: signal loss or the surface behind it
    "glossy": 5,  # rough conductor / glossy: mostly diffuse-like, some specular error
}
"""Material name → uint8 code. `MATERIAL_NAMES` is the inverse."""

MATERIAL_NAMES: dict[int, str] = {code: name for name, code in MATERIALS.items()}

DARK_ALBEDO = 0.05
"""Diffuse albedo below which a pixel is `dark` (renderers classify by it; datasets' `dark_albedo` default)."""

SPECULAR_ALBEDO: dict[int, float] = {MATERIALS["mirror"]: 0.9, MATERIALS["transparent"]: 0.04}
"""Albedo stored for mirror and glass pixels, whose albedo AOV is 0 (no diffuse lobe): a smooth
metal reflects ≈90 % and glass ≈4 % (Fresnel, n = 1.5, normal incidence). This is the reflectance
a return *at that surface* would see; the material code tells the simulator that it is specular.
Renderers store it (`renderers.aovs`); DEPTHOR's baseline reads it back as "no diffuse lobe"."""
