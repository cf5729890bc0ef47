"""The package's layers: no module imports from a layer above its own (docs/design.md draws the same order)."""
import ast
import re
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "ptejax"
# Low to high; a module may import from its own layer and any layer below. Keep docs/design.md's diagram the same.
LAYERS = ("util", "sim", "nn", "data", "pte", "policies", "closedloop", "training", "studies", "checks")


def imported_layers(source: str) -> list[tuple[int, str]]:
    """(line, layer) for every `ptejax.<layer>` an import in the source names (function-local ones too)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            parts = node.module.split(".")
            if parts[0] != "ptejax":
                continue
            if len(parts) > 1:
                out.append((node.lineno, parts[1]))
            else:  # from ptejax import sim, nn
                out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name.split(".")[1]) for a in node.names
                    if a.name.startswith("ptejax.") and len(a.name.split(".")) > 1]
    return out


def upward_imports(layer: str, source: str) -> list[str]:
    """The imports of a module of `layer` that point to a layer above it (or to no known layer)."""
    rank = LAYERS.index(layer)
    return [f"line {n}: ptejax.{to}" for n, to in imported_layers(source)
            if to not in LAYERS or LAYERS.index(to) > rank]


def modules():
    """(layer, path) of every module of the package, top-level ones excepted."""
    return [(p.relative_to(PKG).parts[0], p) for p in sorted(PKG.rglob("*.py")) if len(p.relative_to(PKG).parts) > 1]


def test_every_subpackage_is_a_layer():
    assert sorted({layer for layer, _ in modules()}) == sorted(LAYERS)
    assert sorted(p.name for p in PKG.glob("*.py")) == ["__init__.py"]  # nothing left flat


@pytest.mark.parametrize("layer, path", modules(), ids=lambda x: str(x.relative_to(PKG)) if isinstance(x, Path) else "")
def test_no_module_imports_a_layer_above_its_own(layer, path):
    assert upward_imports(layer, path.read_text()) == [], f"{path.relative_to(PKG)} imports upward"


def test_a_planted_upward_import_is_caught():
    """The check itself: a sim module reaching into the closed loop, in each import form, is refused."""
    src = (PKG / "sim" / "env.py").read_text()
    for planted in ("from ptejax.closedloop import rollout", "import ptejax.training.train",
                    "from ptejax import policies", "def f():\n    from ptejax.closedloop.rollout import Carry"):
        assert upward_imports("sim", src + "\n" + planted + "\n"), planted
    assert upward_imports("sim", src) == []
    assert upward_imports("closedloop", "from ptejax.sim import env\nfrom ptejax.closedloop import sweep") == []


def drawn_layers(design: str) -> tuple:
    """The layers docs/design.md's diagram draws (the code block under '## Layers'), read bottom-up."""
    diagram = re.search(r"^## Layers\n.*?```text\n(.*?)```", design, re.S | re.M).group(1)
    return tuple(m.group(1) for line in reversed(diagram.splitlines()) if (m := re.match(r"\s*(\w+)/\s", line)))


def test_design_doc_draws_the_layers_in_this_order():
    design = (PKG.parent / "docs" / "design.md").read_text()
    assert drawn_layers(design) == LAYERS
    swapped = design.replace(" pte/ ", " PTE_/ ").replace(" data/ ", " pte/ ").replace(" PTE_/ ", " data/ ")
    assert drawn_layers(swapped) != LAYERS  # the check itself: two layers drawn in each other's place
