"""TorchRL over ``airis.VecEnv``: ``GymWrapper`` with the batch size on the Dict action spec.

TorchRL's ``GymWrapper`` (0.15) refuses every Gymnasium *vector* env whose action space is a
``Dict``, airis's or not (``gymnasium.vector.SyncVectorEnv`` of a toy Dict-action env fails the
same way): its Dict conversion returns a ``Composite`` spec of shape ``()`` ("the batch-size
must be set later"), and ``_make_specs`` sets the env's batch size on a Composite observation
spec but not on a Composite action spec, so ``env.action_spec = ...`` raises "The value of
spec.shape (torch.Size([])) must match the env batch size (torch.Size([8]))". This subclass
sets that one shape and changes nothing else.

TorchRL also accepts only vector envs that auto-reset in SAME_STEP mode or not at all, and
prefers ``autoreset_mode="disabled"`` (TorchRL resets the finished envs itself, through
``reset_mask``)::

    import airis
    from airis.torchrl import GymWrapper
    env = GymWrapper(airis.VecEnv(8, autoreset_mode="disabled"))
    rollout = env.rollout(1000, break_when_any_done=False)

The PettingZoo env needs nothing: ``torchrl.envs.PettingZooWrapper(airis.pettingzoo.parallel_env())``.
"""

from __future__ import annotations

from torchrl.data import Composite
from torchrl.envs import GymWrapper as _TorchRLGymWrapper
from torchrl.envs.libs import gym as _tg

__all__ = ["GymWrapper"]


class GymWrapper(_TorchRLGymWrapper):
    """``torchrl.envs.GymWrapper`` whose Dict action spec carries the vector env's batch size."""

    def _make_specs(self, env, batch_size=None) -> None:
        convert = _tg._gym_to_torchrl_spec_transform

        def batched(space, *args, **kwargs):
            spec = convert(space, *args, **kwargs)
            if space is env.action_space and isinstance(spec, Composite) and batch_size is None:
                spec.shape = self.batch_size
            return spec

        # `_make_specs` looks the conversion up in its module at call time.
        _tg._gym_to_torchrl_spec_transform = batched
        try:
            super()._make_specs(env, batch_size)
        finally:
            _tg._gym_to_torchrl_spec_transform = convert
