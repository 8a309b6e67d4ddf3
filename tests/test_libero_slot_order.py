"""benchmarks/libero_slot_order.py: its --first parsing always; with the libero extra, that an env built under the
reordered layout holds the same scene with the chosen slots in front."""

import numpy as np
import pytest

from midas.errors import MidasError
from tests.fixtures import load_benchmark
from tests.test_libero_env import needs_libero


def test_first_is_parsed_and_bad_lists_are_refused():
    script = load_benchmark("libero_slot_order")
    assert script.parse_first("0,2") == [0, 2]
    for bad in ("", "0,0", "-1", "a,b"):
        with pytest.raises(MidasError, match="--first"):
            script.parse_first(bad)


@needs_libero
def test_reordered_env_moves_the_chosen_slots_to_the_front(monkeypatch):
    from midas.config import EnvConfig
    from midas.envs.libero_env import ChunkedLiberoEnv
    from midas.envs.registry import make_env

    script = load_benchmark("libero_slot_order")
    config = EnvConfig(family="libero")
    default = make_env("libero-10-1", "fixed:0", config)
    before = default.reset(seed=0)[0]["state"]
    layout = dict(default.layout)
    default.close()
    monkeypatch.setattr(ChunkedLiberoEnv, "_index_scene", ChunkedLiberoEnv._index_scene)  # restored after the test
    script.use_slot_order([0, 2])
    env = make_env("libero-10-1", "fixed:0", config)
    after = env.reset(seed=0)[0]["state"]
    assert [env.layout[f"object_{k}"] for k in range(3)] == [layout["object_0"], layout["object_2"], layout["object_1"]]
    slot = lambda state, k: state[18 + 9 * k: 27 + 9 * k]  # noqa: E731
    np.testing.assert_array_equal(after[:18], before[:18])  # the robot's part is untouched
    for new, old in ((0, 0), (1, 2), (2, 1), (3, 3)):
        np.testing.assert_array_equal(slot(after, new), slot(before, old))
    env.close()
    script.use_slot_order([9])
    with pytest.raises(MidasError, match="fills slots"):
        make_env("libero-10-1", "fixed:0", config)
