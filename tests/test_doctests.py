"""The runnable examples (``>>>``) in the public docstrings, run through the installed
package (``vehstab.models`` ..., never the top-level folders ``models``/``region``)."""

import doctest
import importlib

import pytest

MODULES = ["vehstab.models.parameters", "vehstab.models.simulate", "vehstab.models.plant",
           "vehstab.region.equilibria", "vehstab.region.stability", "vehstab.ocp.ltv",
           "vehstab.ocp.transcription"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    assert mod.__name__.startswith("vehstab.")
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.failed == 0, f"{res.failed} of {res.attempted} examples failed in {name}"


def test_there_are_examples():
    n = 0
    for name in MODULES:
        finder = doctest.DocTestFinder()
        n += sum(len(t.examples) for t in finder.find(importlib.import_module(name)))
    assert n >= 15
