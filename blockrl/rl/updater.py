"""The TD3 gradient step: the critics every update, the actor and the targets every ``policy_delay`` updates."""
from __future__ import annotations

import time

import torch

from blockrl.rl.loss import TARGET_UPDATES
from blockrl.utils.errors import ConfigError


class TD3Updater:
    """Runs TD3 updates on batches from a :class:`~blockrl.rl.replay.BatchSampler`.

    ``state`` is the run's counter dict (its ``"updates"`` entry is advanced here, so checkpoints see it);
    ``target_update``: ``step`` moves the targets after every actor step, ``iteration`` once per :meth:`train` call
    (ECRL: one polyak step per training round)."""

    def __init__(self, loss, sampler, actor_optim, critic_optim, target_updater, state: dict, policy_delay: int = 2,
                 target_update: str = "step") -> None:
        if target_update not in TARGET_UPDATES:
            raise ConfigError(f"rl.target_update={target_update!r}; allowed values are {list(TARGET_UPDATES)}")
        self.loss, self.sampler, self.state = loss, sampler, state
        self.actor_optim, self.critic_optim, self.target_updater = actor_optim, critic_optim, target_updater
        self.policy_delay, self.target_update = int(policy_delay), target_update

    @property
    def optimizers(self) -> tuple:
        return self.actor_optim, self.critic_optim

    def set_lr(self, lr: float) -> None:
        for optim in self.optimizers:
            for group in optim.param_groups:
                group["lr"] = lr

    @property
    def lr(self) -> float:
        return self.actor_optim.param_groups[0]["lr"]

    def step(self) -> dict:
        """One TD3 gradient step on a fresh batch; a non-finite loss raises ``FloatingPointError`` before the
        optimiser touches the weights."""
        batch = self.sampler.sample()
        loss_q, meta = self.loss.value_loss(batch)
        self._descend(self.critic_optim, loss_q, "critic")
        out = {"loss_qvalue": loss_q.detach(), "q_pred": meta["pred_value"].mean(),
               "q_target": meta["target_value"].mean(),
               "critic/td_error": (meta["pred_value"] - meta["target_value"]).abs().mean()}
        self.state["updates"] += 1
        if self.state["updates"] % self.policy_delay == 0:
            loss_a, meta_a = self.loss.actor_loss(batch)
            self._descend(self.actor_optim, loss_a, "actor")
            if self.target_update == "step":
                self.target_updater.step()
            out["loss_actor"] = loss_a.detach()
            out.update({k: meta_a[k] for k in ("bc_loss", "bc_kept") if k in meta_a})
        return out

    def _descend(self, optim, loss: torch.Tensor, what: str) -> None:
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite {what} loss ({loss.item()}) at update {self.state['updates']}")
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()

    def train(self, n_updates: int) -> dict:
        """``n_updates`` steps; the mean of each logged value over them and the update rate."""
        t0 = time.time()
        logs = [self.step() for _ in range(n_updates)]
        if self.target_update == "iteration" and n_updates:
            self.target_updater.step()
        if not logs:
            return {}
        row = {k: torch.stack([log[k] for log in logs if k in log]).mean().item() for k in logs[-1]}
        row["updates_per_s"] = n_updates / max(time.time() - t0, 1e-9)
        return row
