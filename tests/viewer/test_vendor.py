"""The page's three.js bundle (``make viewer``: tools/viewer/copy-vendor.mjs) exports every name
the page's modules use; a stale bundle (a new ``THREE.Name`` in static/*.js, no rebuild) is
named here instead of as a TypeError in the page."""

from __future__ import annotations

import re

from .conftest import STATIC

BUNDLE = STATIC / "vendor" / "three.bundle.js"


def _used() -> set[str]:
    names = set()
    for path in STATIC.glob("*.js"):
        names |= set(re.findall(r"\bTHREE\.([A-Za-z_$][\w$]*)", path.read_text(encoding="utf-8")))
    return names


def _exported(text: str) -> set[str]:
    # the bundle ends with one `export{a as Name,...}` statement (esbuild's ESM output)
    found = re.findall(r"export\s*\{([^}]*)\}", text)
    assert found, "three.bundle.js has no export statement: rebuild it (make viewer)"
    out = set()
    for part in found[-1].split(","):
        bits = part.strip().split(" as ")
        out.add(bits[-1].strip())
    return out


def test_bundle_exports_every_name_the_page_uses(require):
    require(BUNDLE.is_file, "three.js is not built (`make viewer` bundles it)")
    used = _used()
    assert len(used) > 10  # the page draws with three.js: the scan found its names
    missing = sorted(used - _exported(BUNDLE.read_text(encoding="utf-8")) - {"OrbitControls"})
    assert not missing, f"three.bundle.js lacks {', '.join(missing)}: run `make viewer` to rebuild it"
    assert "OrbitControls" in _exported(BUNDLE.read_text(encoding="utf-8"))


def test_modules_import_three_only_from_the_bundle():
    """Every import of three.js in the page goes to the one bundle (a module importing the
    unbundled build would load a second copy of the library)."""
    for path in STATIC.glob("*.js"):
        for spec in re.findall(r"""from\s+["']([^"']+)["']""", path.read_text(encoding="utf-8")):
            if "vendor" in spec or "three" in spec:
                assert spec == "./vendor/three.bundle.js", f"{path.name} imports {spec}"
    html = (STATIC / "index.html").read_text(encoding="utf-8")
    assert "/static/vendor/three.bundle.js" in html and "three.module.js" not in html
