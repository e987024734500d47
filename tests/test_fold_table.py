"""The one fold-angle table (companion/fold_table.py) that the controller's inertia, the mixer, the
flight core's CoG frame and the simulated airframe interpolate on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import vehicle as vm
from companion.cog_frame import CogFrame
from companion.control.controller import InertiaTable
from companion.control.mixer import Mixer
from companion.fold_table import FoldTable, grid_nodes, grid_rad


def test_rows_are_exact_on_the_nodes_and_linear_between_them():
    table = FoldTable(0.0, 1.0, [(0.0, 10.0), (2.0, 10.0), (2.0, 30.0)])
    assert list(table(0.0)) == [0.0, 10.0] and list(table(0.5)) == [2.0, 10.0] and list(table(1.0)) == [2.0, 30.0]
    assert list(table(0.25)) == pytest.approx([1.0, 10.0]) and list(table(0.75)) == pytest.approx([2.0, 20.0])
    assert table.at(0.75) == pytest.approx([2.0, 20.0]) and table.first(0.25) == pytest.approx(1.0)
    # outside the range the end rows hold
    assert list(table(-3.0)) == [0.0, 10.0] and table.at(7.0) == pytest.approx([2.0, 30.0])
    with pytest.raises(ValueError):
        FoldTable(0.0, 1.0, [(1.0,)])


def test_the_grid_has_a_node_per_degree_over_the_fold_range():
    frame = vm.VehicleParams().frame
    nodes = grid_nodes(frame.fold_min_rad, frame.fold_max_rad)
    assert nodes == round(math.degrees(frame.fold_max_rad - frame.fold_min_rad)) + 1
    angles = grid_rad(frame.fold_min_rad, frame.fold_max_rad, nodes)
    assert angles[0] == frame.fold_min_rad and angles[-1] == frame.fold_max_rad


@pytest.mark.parametrize("deg", [0.0, 12.3, 35.0, 51.7, 70.0])
def test_every_user_of_the_table_matches_the_model_between_the_nodes(deg):
    params = vm.VehicleParams()
    fold = math.radians(deg)
    props = vm.mass_properties(params, fold)
    assert InertiaTable(params)(fold) == pytest.approx(tuple(np.diag(props.inertia_kgm2)), rel=1e-4)
    assert Mixer(params).allocation_inverse(fold) == pytest.approx(np.linalg.inv(vm.allocation_matrix(params, fold)),
                                                                   abs=1e-4 * np.abs(np.linalg.inv(vm.allocation_matrix(params, 0.0))).max())
    assert CogFrame(params, 0.02).height_m(fold) == pytest.approx(float(props.cog_c_m[2]) + 0.02, abs=1e-5)
