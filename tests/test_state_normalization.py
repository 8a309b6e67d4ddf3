"""benchmarks/state_normalization.py and Stage I's re-centring: a state value far outside the pretraining
normalisation swamps its token, so the context hardly moves with the object's position until it is re-centred."""

import numpy as np
import torch

from midas.policies import GeneralistPolicy
from tests.fixtures import load_benchmark


def test_a_far_out_value_hides_its_objects_position_until_recentred(tiny_base, door_unlock_demo):
    script = load_benchmark("state_normalization")
    policy = GeneralistPolicy.load(tiny_base)
    states = torch.from_numpy(door_unlock_demo.states)
    instructions = [door_unlock_demo.instruction] * len(states)
    assert [name for name, _ in script.object_slots(policy)] == ["object_1", "object_2"]
    # object_1's orientation (values 7-10) as if pretraining had never varied it: mean 0, std at the 1e-2 floor
    mean, std = states.mean(dim=0), states.std(dim=0).clamp_min(0.05)
    mean[7:11], std[7:11] = 0.0, 1e-2
    policy.state_mean.copy_(mean)
    policy.state_std.copy_(std)
    before = script.report(policy, states, instructions, shift=0.05)
    assert before["tokens"]["object_1"]["max_abs_z"] > 50
    moved = policy.recenter_state_normalization(states, max_sd=3.0)
    assert set(moved) <= set(range(7, 11)) and moved
    after = script.report(policy, states, instructions, shift=0.05)
    assert after["tokens"]["object_1"]["max_abs_z"] < 10
    assert after["context_shift"]["object_1"]["x"] > 3 * before["context_shift"]["object_1"]["x"]
    # the other object's token was not touched
    assert after["tokens"]["object_2"] == before["tokens"]["object_2"]
    assert np.isclose(after["context_shift"]["object_2"]["y"], before["context_shift"]["object_2"]["y"], rtol=0.5)
