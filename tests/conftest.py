"""Shared fixtures: one small CPU env per session (Warp compiles kernels on first use)."""

import os

import pytest

os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")  # keep CPU tests off any GPU


@pytest.fixture(scope="session")
def plane_sim():
    from newton_go2.env.sim import Go2Sim, SimCfg

    return Go2Sim(4, "cpu", SimCfg(seed=0))


@pytest.fixture(scope="session")
def a1_env():
    """A small A1 env (infinite plane) shared by the env tests."""
    from newton_go2.env.go2_env import Go2Env

    return Go2Env("A1", 4, "cpu", seed=0)
