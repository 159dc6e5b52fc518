"""Panel layout: logical grid <-> WS2812B chain order."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from led_tx.layout import ChainOrder, PanelLayout


@st.composite
def layouts(draw: st.DrawFn) -> PanelLayout:
    pr = draw(st.integers(1, 4))
    pc = draw(st.integers(1, 4))
    n = draw(st.integers(1, 5))
    positions = [(r, c) for r in range(pr) for c in range(pc)]
    order: ChainOrder | tuple[tuple[int, int], ...] = draw(
        st.one_of(
            st.sampled_from(list(ChainOrder)),
            st.permutations(positions).map(tuple),
        )
    )
    rotations = tuple(
        draw(st.lists(st.sampled_from([0, 90, 180, 270]), min_size=pr * pc, max_size=pr * pc))
    )
    return PanelLayout(pr, pc, n, order, draw(st.sampled_from(list(ChainOrder))), rotations)


@given(layouts())
def test_mapping_is_a_bijection(layout: PanelLayout) -> None:
    indices = [layout.chain_index(r, c) for r in range(layout.rows) for c in range(layout.cols)]
    assert sorted(indices) == list(range(layout.n_leds))
    for i in range(layout.n_leds):
        assert layout.chain_index(*layout.grid_position(i)) == i


@given(layouts())
def test_to_chain_and_back(layout: PanelLayout) -> None:
    rng = np.random.default_rng(layout.n_leds)
    grid = rng.integers(0, 256, (layout.rows, layout.cols, 3), dtype=np.uint8)
    chain = layout.to_chain(grid)
    assert chain.shape == (layout.n_leds, 3)
    for i in range(layout.n_leds):
        r, c = layout.grid_position(i)
        assert (chain[i] == grid[r, c]).all()
    assert (layout.from_chain(chain) == grid).all()


@given(layouts())
def test_each_panel_occupies_one_contiguous_run_of_the_chain(layout: PanelLayout) -> None:
    n = layout.panel_size
    for start in range(0, layout.n_leds, n * n):
        panels = {
            (r // n, c // n) for r, c in map(layout.grid_position, range(start, start + n * n))
        }
        assert len(panels) == 1


def test_default_serpentine_matches_hand_checked_indices() -> None:
    layout = PanelLayout()
    assert (layout.rows, layout.cols, layout.n_leds) == (12, 12, 144)
    hand = {
        (0, 0): 0,  # data in: first panel, first LED
        (0, 3): 3,  # end of the first row inside panel 0
        (1, 3): 4,  # serpentine: second row runs right to left
        (1, 0): 7,
        (2, 0): 8,  # third row left to right again
        (3, 3): 12,  # fourth row right to left
        (3, 0): 15,  # last LED of panel 0
        (0, 4): 16,  # panel (0, 1) starts
        (0, 8): 32,  # panel (0, 2)
        (4, 8): 48,  # serpentine across panels: second panel row starts on the right
        (4, 11): 51,
        (4, 4): 64,  # panel (1, 1)
        (4, 0): 80,  # panel (1, 0)
        (8, 0): 96,  # third panel row back on the left
        (11, 11): 140,
        (11, 8): 143,  # last LED of the chain
    }
    for (r, c), index in hand.items():
        assert layout.chain_index(r, c) == index, (r, c)
        assert layout.grid_position(index) == (r, c)


def test_progressive_wiring_and_rotation_by_hand() -> None:
    layout = PanelLayout(1, 2, 2, ChainOrder.PROGRESSIVE, ChainOrder.PROGRESSIVE, (0, 90))
    # Panel 0 unrotated: 0 1 / 2 3. Panel 1 turned clockwise: its own 4 5 / 6 7 becomes 6 4 / 7 5.
    expected = np.array([[0, 1, 6, 4], [2, 3, 7, 5]])
    got = np.array([[layout.chain_index(r, c) for c in range(4)] for r in range(2)])
    assert (got == expected).all()


def test_explicit_panel_order() -> None:
    layout = PanelLayout(1, 2, 1, ((0, 1), (0, 0)))
    assert layout.chain_index(0, 1) == 0
    assert layout.chain_index(0, 0) == 1


def test_physical_size() -> None:
    layout = PanelLayout(led_pitch_m=0.01, panel_gap_m=0.005)
    assert layout.width_m == pytest.approx(3 * 0.04 + 2 * 0.005)
    assert layout.height_m == pytest.approx(layout.width_m)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"panel_rows": 0}, "panel_rows"),
        ({"panel_size": 2.5}, "panel_size"),
        ({"rotations": 45}, "rotation"),
        ({"rotations": (0, 90)}, "one entry per panel"),
        ({"panel_order": ((0, 0),) * 9}, "exactly once"),
        ({"panel_order": "zigzag"}, "zigzag"),
        ({"led_pitch_m": 0.0}, "led_pitch_m"),
        ({"panel_gap_m": -1.0}, "panel_gap_m"),
    ],
)
def test_bad_configuration_is_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PanelLayout(**kwargs)  # type: ignore[arg-type]


def test_bad_arrays_and_indices_are_refused() -> None:
    layout = PanelLayout()
    with pytest.raises(ValueError, match="shape"):
        layout.to_chain(np.zeros((12, 11, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        layout.to_chain(np.zeros((12, 12, 3), dtype=np.int32))
    with pytest.raises(ValueError, match="shape"):
        layout.from_chain(np.zeros((143, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="outside"):
        layout.chain_index(12, 0)
    with pytest.raises(ValueError, match="outside"):
        layout.grid_position(144)
