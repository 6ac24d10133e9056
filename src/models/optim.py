"""Adam with less Python per step: the same fused kernel as ``torch.optim.Adam(fused=True)`` on the same state.

At the paper's batch of 4 a step of the 3x50 network takes ~2.5 ms, and ``Adam.step`` ~0.17 ms of it, most
of that the generic per-step bookkeeping (grouping tensors by device and dtype, state checks) rather than
the kernel (docs/performance.md). `LeanAdam` calls the kernel directly once every parameter has
state; the updates and the state dict are bit for bit those of ``torch.optim.Adam(fused=True)``
(tests/test_training_step.py), so checkpoints move freely between the two.
"""

from __future__ import annotations

import torch


class LeanAdam(torch.optim.Adam):
    """``torch.optim.Adam``, fused unless ``fused=False``; the first step, and any configuration the short path
    does not cover (not fused, amsgrad, maximize, capturable, differentiable, a tensor learning rate, a
    parameter off the CPU or not float32, a parameter without state), take ``torch.optim.Adam``'s own step."""

    def __init__(self, params, **kwargs):
        kwargs.setdefault("fused", True)
        super().__init__(params, **kwargs)

    def _short_path(self) -> list[tuple[dict, list, list, list, list, list]] | None:
        groups = []
        for group in self.param_groups:
            if (not group["fused"] or group["amsgrad"] or group["maximize"] or group["capturable"] or group["differentiable"]
                    or isinstance(group["lr"], torch.Tensor)):  # fmt: skip
                return None
            params, grads, exp_avgs, exp_avg_sqs, steps = [], [], [], [], []
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state.get(p)
                if not state or p.device.type != "cpu" or p.dtype != torch.float32 or p.grad.is_sparse:
                    return None
                params.append(p)
                grads.append(p.grad)
                exp_avgs.append(state["exp_avg"])
                exp_avg_sqs.append(state["exp_avg_sq"])
                steps.append(state["step"])
            groups.append((group, params, grads, exp_avgs, exp_avg_sqs, steps))
        return groups

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        groups = self._short_path()
        if groups is None:
            super().step()  # the closure, if any, has run above
            return loss
        for group, params, grads, exp_avgs, exp_avg_sqs, steps in groups:
            if not params:
                continue
            beta1, beta2 = group["betas"]
            torch._foreach_add_(steps, 1)
            kernel = torch._fused_adamw_ if group.get("decoupled_weight_decay") else torch._fused_adam_
            kernel(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=group["lr"], beta1=beta1,
                   beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"], maximize=False,
                   grad_scale=None, found_inf=None)  # fmt: skip
        return loss
