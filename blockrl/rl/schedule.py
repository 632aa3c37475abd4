"""``rl.lr_drop``: a late learning-rate drop that keeps what the climb found (not in the paper).

Near the top of the climb the policy moves between good and less good solutions at 5e-4; a smaller step keeps what
it found. The drop happens once, at the first evaluation at or above ``at_success``, and its frame is checkpointed,
so a resume keeps the lower rate (and a resumed run whose best evaluation already reached it drops at once)."""
from __future__ import annotations

from blockrl.utils.errors import ConfigError


class LrDrop:
    def __init__(self, lr: float, at_success: float | None = None, drop_lr: float = 1e-4) -> None:
        if at_success is not None and not 0.0 <= float(at_success) <= 1.0:
            raise ConfigError(f"rl.lr_drop.at_success={at_success} is a success rate: give one in [0, 1] or null")
        if not float(drop_lr) > 0.0:
            raise ConfigError(f"rl.lr_drop.lr={drop_lr} must be a positive learning rate")
        self.lr = float(lr)
        self.at = None if at_success is None else float(at_success)
        self.to = float(drop_lr)

    @classmethod
    def from_config(cls, rl: dict) -> "LrDrop":
        drop = rl["lr_drop"] or {}
        return cls(rl["lr"], drop.get("at_success"), drop.get("lr", 1e-4))

    def current(self, state: dict) -> float:
        """``rl.lr``, or ``rl.lr_drop.lr`` once an evaluation has reached ``at_success``."""
        return self.to if self.at is not None and state.get("lr_dropped_at") is not None else self.lr

    def maybe_drop(self, state: dict, updater, success: float) -> bool:
        """Drop the rate for good if ``success`` reaches the trigger for the first time; True if it dropped."""
        if self.at is None or state.get("lr_dropped_at") is not None or success < self.at:
            return False
        state["lr_dropped_at"] = int(state["frames"])
        updater.set_lr(self.to)
        print(f"[blockrl-train] eval success {success:.3f} >= rl.lr_drop.at_success={self.at}: "
              f"lr {self.lr:g} -> {self.to:g} from frame {state['frames']}")
        return True
