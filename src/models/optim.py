"""Adam with less Python per step: the same fused kernel as ``torch.optim.Adam(fused=True)`` on the same state.

At the paper's batch of 4, right after the LSTM's kernels, ``zero_grad`` and ``Adam.step`` took ~0.32 ms
of a ~2.2 ms step, and the kernel ~0.07 ms of it (docs/performance.md). The rest was generic per-step
bookkeeping: profiler scopes, grouping the tensors by device and dtype, state checks, and incrementing 18
step counters one by one (a loop on CPU). `LeanAdam` builds its tensor lists once, keeps the step
counters as views of one buffer (one increment for all), calls the kernel, and enters torch's profiler
scope and step hooks only when a hook is registered. Its updates and state dict
are bit for bit those of ``torch.optim.Adam(fused=True)`` (tests/test_training_step.py), so checkpoints
move freely between the two.
"""

from __future__ import annotations

import torch
from torch.optim.optimizer import _global_optimizer_post_hooks, _global_optimizer_pre_hooks


class LeanAdam(torch.optim.Adam):
    """``torch.optim.Adam``, fused unless ``fused=False``. The first step, and any configuration the short path
    does not cover (not fused, amsgrad, maximize, capturable, differentiable, a tensor learning rate, a
    parameter off the CPU or not float32, or without a gradient or state, a GradScaler's scale), take
    ``torch.optim.Adam``'s step."""

    def __init__(self, params, **kwargs):
        kwargs.setdefault("fused", True)
        super().__init__(params, **kwargs)
        self._lists: list[tuple[dict, list, list, list, list, torch.Tensor]] | None = None
        self._state_count = 0

    def __setstate__(self, state):  # load_state_dict and unpickling: the state's tensors are new
        super().__setstate__(state)
        self._lists = None

    def add_param_group(self, param_group):
        super().add_param_group(param_group)
        self._lists = None

    def _build_lists(self) -> list | None:
        """Per group: (group, params, exp_avgs, exp_avg_sqs, step views, their buffer); None if not covered."""
        lists = []
        for group in self.param_groups:
            params = group["params"]
            states = [self.state.get(p) for p in params]
            if not all(states) or any(p.device.type != "cpu" or p.dtype != torch.float32 for p in params):
                return None
            # The step counters become views of one buffer, so that one add_ increments them all.
            buffer = torch.stack([s["step"] for s in states]) if params else torch.zeros(0)
            for i, s in enumerate(states):
                s["step"] = buffer[i]
            lists.append((group, params, [s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states],
                          [s["step"] for s in states], buffer))  # fmt: skip
        return lists

    @staticmethod
    def _covered(group: dict) -> bool:
        return (group["fused"] and not (group["amsgrad"] or group["maximize"] or group["capturable"]
                                        or group["differentiable"] or isinstance(group["lr"], torch.Tensor)))  # fmt: skip

    def zero_grad(self, set_to_none: bool = True) -> None:
        if not set_to_none:
            return super().zero_grad(set_to_none=False)
        for group in self.param_groups:
            for p in group["params"]:
                p.grad = None

    def step(self, closure=None):
        if (self._optimizer_step_pre_hooks or self._optimizer_step_post_hooks or _global_optimizer_pre_hooks
                or _global_optimizer_post_hooks):  # fmt: skip
            return _hooked_step(self, closure)
        return self._step(closure)

    # Tells torch.optim not to wrap `step` in its profiler scope and hook calls, which cost ~40 µs per step at
    # batch 4; `step` takes that wrapped route itself whenever a hook is registered.
    step.hooked = True

    @torch.no_grad()
    def _step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        # Rebuilt when the state was replaced or cleared, or a group's params list edited in place.
        if self._lists is not None and (len(self.state) != self._state_count
                                        or any(len(ps) != len(ms) for _, ps, ms, *_ in self._lists)):  # fmt: skip
            self._lists = None
        covered = all(self._covered(g) for g in self.param_groups)
        if self._lists is None and covered:
            self._lists = self._build_lists()
            self._state_count = len(self.state)
        grads = None
        # A GradScaler's inf check and unscaling (grad_scale, found_inf) are torch's step's to apply.
        if (self._lists is not None and covered
                and getattr(self, "grad_scale", None) is None and getattr(self, "found_inf", None) is None):  # fmt: skip
            grads = [[p.grad for p in params] for _, params, *_ in self._lists]
            # A parameter without a gradient is skipped by torch's step. (A sparse one the kernel refuses.)
            if any(g is None for gs in grads for g in gs):
                grads = None
        if grads is None:
            # torch.optim.Adam's own step, without the hook wrapper torch may have put on it: `step` ran the hooks.
            adam_step = torch.optim.Adam.step
            if getattr(adam_step, "hooked", False):
                adam_step = adam_step.__wrapped__
            adam_step(self)  # the closure, if any, has run above
            return loss
        for (group, params, exp_avgs, exp_avg_sqs, steps, buffer), group_grads in zip(self._lists, grads, strict=True):
            if not params:
                continue
            beta1, beta2 = group["betas"]
            buffer.add_(1)
            kernel = torch._fused_adamw_ if group.get("decoupled_weight_decay") else torch._fused_adam_
            kernel(params, group_grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=group["lr"], beta1=beta1,
                   beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"], maximize=False,
                   grad_scale=None, found_inf=None)  # fmt: skip
        return loss


_hooked_step = torch.optim.Optimizer.profile_hook_step(LeanAdam._step)
