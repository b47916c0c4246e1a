"""Camera shading (ObsConfig.shading): unlit clouds hold the lit ones' points and masks, and each
point's colour is its surface's base colour; old data reads as lit, so its policies observe alike."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bagbc.errors import UserError
from bagbc.sim.observe import ObsConfig, obs_config

ENV = "BagbcOpenDrawer-v1"


def _cloud(shading: str) -> dict:
    from bagbc.envs.scene import make_observed_env
    from bagbc.tasks import get_task

    env, observer = make_observed_env(ENV, ObsConfig(points=256, shading=shading), get_task(ENV).groups,
                                      control_mode="pd_ee_delta_pose", env_kwargs={"split": "val"})
    try:
        obs, _ = env.reset(seed=3)
        for _ in range(3):
            obs, *_ = env.step(env.action_space.sample() * 0)
        pc = obs["pointcloud"]
        handle = env.unwrapped.specs[0].handle_color
        return {"xyzw": pc["xyzw"][0].numpy(), "seg": pc["segmentation"][0, :, 0].numpy(),
                "rgb": pc["rgb"][0].numpy(), "handle_color": handle,
                "handle_ids": [int(i) for h in env.unwrapped.target_handle for i in np.atleast_1d(h.per_scene_id.cpu().numpy())]}
    finally:
        env.close()


def test_unlit_points_and_masks_are_the_lit_ones_and_colours_the_base_colours():
    lit, unlit = _cloud("lit"), _cloud("unlit")
    np.testing.assert_array_equal(lit["seg"], unlit["seg"])  # the same pixels of the same links
    seen = lit["xyzw"][:, 3] > 0
    near = seen & (np.linalg.norm(lit["xyzw"][:, :3], axis=1) < 3.0)
    assert near.sum() > 5000
    # lit positions come in whole millimetres, unlit ones exact
    assert np.abs(lit["xyzw"][near, :3] - unlit["xyzw"][near, :3]).max() < 2e-3
    handle = np.isin(unlit["seg"], lit["handle_ids"])
    assert handle.sum() > 0
    want = np.round(np.asarray(lit["handle_color"]) * 255)
    assert np.abs(unlit["rgb"][handle].astype(int) - want).max() <= 1  # unlit: exactly the base colour
    assert np.abs(lit["rgb"][handle].astype(int) - want).max() > 1  # lit: shaded


def test_new_data_is_unlit_and_data_from_before_reads_as_lit(pick_dataset):
    manifest = json.loads((pick_dataset / "manifest.json").read_text())
    assert manifest["obs"]["shading"] == "unlit"
    old = {k: v for k, v in manifest["obs"].items() if k != "shading"}
    assert obs_config(old).shading == "lit"
    assert obs_config(manifest["obs"]).shading == "unlit"
    with pytest.raises(UserError, match="--obs.shading must be unlit or lit"):
        ObsConfig(shading="glossy").validate()
