//! openpi's learning-rate schedule (optax `warmup_cosine_decay_schedule`) assembled from Burn's
//! schedulers: linear warmup from `peak/(warmup+1)` to `peak` over `warmup` steps, cosine from
//! `peak` to `end` until `decay_steps`, then constant at `end` (optax clamps; Burn's cosine
//! alone would rise again).

use burn::lr_scheduler::LrSchedulerConfig;
use burn::lr_scheduler::cosine::CosineAnnealingLrSchedulerConfig;
use burn::lr_scheduler::linear::LinearLrSchedulerConfig;
use burn::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use burn::lr_scheduler::sequential::SequentialLrSchedulerConfig;

use crate::recipe::ScheduleSection;

/// Burn's scheduler for `s`; its `step()` returns the rate of step 0, 1, … in turn.
pub fn warmup_cosine(s: &ScheduleSection) -> Result<ModuleLrScheduler, String> {
    let mut schedulers = Vec::new();
    let mut milestones = Vec::new();
    if s.warmup_steps > 0 {
        schedulers.push(LrSchedulerConfig::Linear(LinearLrSchedulerConfig::new(
            s.peak_lr / (s.warmup_steps as f64 + 1.0),
            s.peak_lr,
            s.warmup_steps,
        )));
        milestones.push(s.warmup_steps);
    }
    schedulers.push(LrSchedulerConfig::Cosine(
        CosineAnnealingLrSchedulerConfig::new(s.peak_lr, s.decay_steps - s.warmup_steps)
            .with_min_lr(s.end_lr),
    ));
    milestones.push(s.decay_steps);
    schedulers.push(LrSchedulerConfig::Constant(s.end_lr));
    SequentialLrSchedulerConfig::new(schedulers, milestones).init()
}

/// The same schedule in closed form (optax's formula), for checks.
pub fn warmup_cosine_at(s: &ScheduleSection, step: usize) -> f64 {
    let init = s.peak_lr / (s.warmup_steps as f64 + 1.0);
    if step < s.warmup_steps {
        return init + (s.peak_lr - init) * step as f64 / s.warmup_steps as f64;
    }
    let span = (s.decay_steps - s.warmup_steps) as f64;
    let t = ((step - s.warmup_steps) as f64).min(span) / span;
    s.end_lr + (s.peak_lr - s.end_lr) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn burn_schedule_matches_optax_formula() {
        for (warmup, decay) in [(1000, 30000), (0, 50), (3, 10)] {
            let s = ScheduleSection {
                peak_lr: 2.5e-5,
                warmup_steps: warmup,
                decay_steps: decay,
                end_lr: 2.5e-6,
            };
            let mut sched = warmup_cosine(&s).unwrap();
            for step in 0..decay + 100 {
                let got = sched.step().base();
                let want = warmup_cosine_at(&s, step);
                assert!(
                    (got - want).abs() <= 1e-12 * s.peak_lr.max(want),
                    "step {step}: {got} vs {want}"
                );
            }
        }
        let s = ScheduleSection {
            peak_lr: 2.5e-5,
            warmup_steps: 1000,
            decay_steps: 30000,
            end_lr: 2.5e-6,
        };
        assert!((warmup_cosine_at(&s, 0) - 2.5e-5 / 1001.0).abs() < 1e-15);
        assert!((warmup_cosine_at(&s, 1000) - 2.5e-5).abs() < 1e-15);
        assert!((warmup_cosine_at(&s, 30000) - 2.5e-6).abs() < 1e-15);
    }
}
