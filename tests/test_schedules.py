"""Learning-rate schedules (modules/schedules.py): torch's, except that a resume follows the run's settings."""

import warnings

import pytest
import torch

from ems_lightning.modules.schedules import RunExponentialLR, RunMultiStepLR


def _optimizer(lr: float = 1e-3) -> torch.optim.Optimizer:
    return torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=lr)


def _rates(scheduler_of, epochs: int) -> list[float]:
    opt = _optimizer()
    sched = scheduler_of(opt)
    rates = []
    for _ in range(epochs):
        opt.step()
        sched.step()
        rates.append(opt.param_groups[0]["lr"])
    return rates


@pytest.mark.parametrize(("ours", "torchs"), [
    (lambda o: RunExponentialLR(o, gamma=0.1 ** 0.1), lambda o: torch.optim.lr_scheduler.ExponentialLR(o, 0.1 ** 0.1)),
    (lambda o: RunMultiStepLR(o, [3, 6], 0.1), lambda o: torch.optim.lr_scheduler.MultiStepLR(o, [3, 6], 0.1)),
])
def test_a_fresh_run_gets_torchs_rates_bit_for_bit(ours, torchs):
    assert _rates(ours, 10) == _rates(torchs, 10)


@pytest.mark.parametrize("scheduler_of", [lambda o: RunExponentialLR(o, gamma=0.1 ** 0.1),
                                          lambda o: RunMultiStepLR(o, [3, 6, 6], 0.1)])
def test_the_closed_form_that_a_resume_uses_is_the_chained_schedule(scheduler_of):
    """``lr_at_epoch(e)`` (what a resume with other settings sets) equals the rate torch's chained steps reach
    at epoch ``e``; a milestone listed twice decays twice, as in torch."""
    sched = scheduler_of(_optimizer())
    assert [sched.lr_at_epoch(e)[0] for e in range(1, 11)] == pytest.approx(_rates(scheduler_of, 10), rel=1e-12)


def _resume(scheduler_of_old, scheduler_of_new, epochs_done: int, lr_new: float = 1e-3):
    """Train ``epochs_done`` epochs under the old scheduler, then restore both states as Lightning does
    (the optimizer first, then the scheduler) into a run built with the new settings."""
    opt = _optimizer()
    sched = scheduler_of_old(opt)
    for _ in range(epochs_done):
        opt.step()
        sched.step()
    resumed_opt = _optimizer(lr_new)
    resumed = scheduler_of_new(resumed_opt)
    resumed_opt.load_state_dict(opt.state_dict())
    resumed.load_state_dict(sched.state_dict())
    return resumed_opt, resumed


def test_a_resume_with_more_epochs_spreads_the_decay_over_them():
    """RootFinder: lr_decay 0.1 over max_epochs; 1 epoch done of a 1-epoch run, resumed for 2 epochs."""
    opt, sched = _resume(lambda o: RunExponentialLR(o, gamma=0.1), lambda o: RunExponentialLR(o, gamma=0.1 ** 0.5), 1)
    assert opt.param_groups[0]["lr"] == pytest.approx(1e-3 * 0.1 ** 0.5) and sched.gamma == pytest.approx(0.1 ** 0.5)
    opt.step()
    sched.step()
    assert opt.param_groups[0]["lr"] == pytest.approx(1e-4)  # lr · lr_decay after the 2 epochs


def test_a_resume_with_other_milestones_or_lr_uses_them_at_the_restored_epoch():
    opt, sched = _resume(lambda o: RunMultiStepLR(o, [2], 0.1), lambda o: RunMultiStepLR(o, [4], 0.1), 3)
    assert opt.param_groups[0]["lr"] == pytest.approx(1e-3)  # epoch 3 is before the new milestone 4
    opt.step()
    sched.step()
    assert opt.param_groups[0]["lr"] == pytest.approx(1e-4)
    opt, _ = _resume(lambda o: RunMultiStepLR(o, [2], 0.1), lambda o: RunMultiStepLR(o, [2], 0.1), 3, lr_new=5e-3)
    assert opt.param_groups[0]["lr"] == pytest.approx(5e-4)


def test_a_resume_with_the_same_settings_restores_the_state_exactly():
    old = lambda o: RunExponentialLR(o, gamma=0.1 ** (1 / 3))  # noqa: E731
    opt, sched = _resume(old, old, 2)
    assert opt.param_groups[0]["lr"] == _rates(old, 2)[-1]  # the chained product, not the closed form
    opt.step()
    sched.step()
    assert opt.param_groups[0]["lr"] == _rates(old, 3)[-1]


def test_milestones_a_run_never_reaches_are_warned_about():
    """The paper's ``lr_milestones: [60]`` in a 20-epoch run never decays the learning rate: say so."""
    from ems_lightning.modules.schedules import warn_unreached_milestones

    with pytest.warns(UserWarning, match=r"milestones \[60\].*trainer.max_epochs=20"):
        assert warn_unreached_milestones([60], 20) == [60]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_unreached_milestones([60], 100) == []
        assert warn_unreached_milestones([59], 60) == []  # fires at epoch 59, the run's last
        assert warn_unreached_milestones([60], None) == [] and warn_unreached_milestones([60], -1) == []
    with pytest.warns(UserWarning, match=r"\[60\]"):
        assert warn_unreached_milestones([30, 60], 60) == [60]
