"""One registry helper: every unknown name fails alike, listing the valid names."""

from __future__ import annotations

import pytest

from sb3_rmbil.dynamics import DYNAMICS_STRUCTURES, SOLVERS
from sb3_rmbil.networks import ACTIVATIONS
from sb3_rmbil.noise_injection import NOISE_MODES, NOISE_TARGETS
from sb3_rmbil.presets import PRESETS
from sb3_rmbil.registry import Registry


@pytest.mark.parametrize("registry", [SOLVERS, DYNAMICS_STRUCTURES, ACTIVATIONS, NOISE_MODES, NOISE_TARGETS, PRESETS])
def test_unknown_names_list_the_valid_ones(registry: Registry) -> None:
    with pytest.raises(ValueError, match=f"Unknown {registry.kind} 'nope'; valid names are") as err:
        registry.get("nope")
    assert all(repr(name) in str(err.value) for name in registry)
    first = next(iter(registry))
    assert registry.get(first) is registry[first]


def test_hints_and_check_all() -> None:
    with pytest.raises(ValueError, match="no 'adams'"):
        SOLVERS.get("adams")
    assert PRESETS.check_all(["tiny", "paper"]) == ["tiny", "paper"]
    with pytest.raises(ValueError, match="'x'"):
        PRESETS.check_all(["tiny", "x"])
