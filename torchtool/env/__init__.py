"""The simulated 2-D world of Forestier & Oudeyer (ICDL 2016): DMP-driven arm, stick and toy (model.md §1)."""

from torchtool.env.playground import Outcome, handle_noise, reset_context, rollout

__all__ = ["Outcome", "handle_noise", "reset_context", "rollout"]
