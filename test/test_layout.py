"""The package's import graph is a DAG: no import cycle, function-local imports included."""

from __future__ import annotations

import textwrap
from pathlib import Path

from import_graph import cycles, import_graph

import biomech_ekf

PACKAGE = Path(biomech_ekf.__file__).parent


def test_the_package_has_no_import_cycle() -> None:
    assert cycles(import_graph(PACKAGE)) == [], "import cycle(s); see python test/import_graph.py biomech_ekf"


def _package(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / "pkg" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
    return root / "pkg"


def test_a_sibling_taken_through_the_package_is_no_cycle_a_reexported_name_is(tmp_path: Path) -> None:
    init = "from pkg.reader import read\nfrom pkg.util import helper\n"  # re-exports both
    reader = "from pkg import util\n\ndef read(): return util.helper()\n"  # a sibling, via the package
    sibling = _package(tmp_path / "a", {"__init__.py": init, "reader.py": reader, "util.py": "def helper(): ...\n"})
    assert import_graph(sibling)["pkg.reader"] == {"pkg.util"}
    assert cycles(import_graph(sibling)) == []
    # util takes a name that only the package's __init__ has: util -> pkg -> reader -> util
    name = _package(tmp_path / "b", {"__init__.py": init, "reader.py": reader, "util.py": "from pkg import read\n"})
    assert cycles(import_graph(name)) == [["pkg", "pkg.reader", "pkg.util"]]


def test_function_local_imports_count_type_checking_ones_do_not(tmp_path: Path) -> None:
    package = _package(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "from pkg.b import B\n",
            "b.py": textwrap.dedent(
                """\
                from typing import TYPE_CHECKING
                if TYPE_CHECKING:
                    from pkg.c import C
                class B:
                    def run(self):
                        from .a import __name__ as _
                """
            ),
            "c.py": "from pkg.b import B\n",
        },
    )
    assert import_graph(package, top_level_only=True)["pkg.b"] == set()
    assert import_graph(package)["pkg.b"] == {"pkg.a"}  # relative, inside a method
    assert cycles(import_graph(package)) == [["pkg.a", "pkg.b"]]
    assert cycles(import_graph(package, top_level_only=True)) == []
