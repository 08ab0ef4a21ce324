//! A `#![no_std]` static library with its own panic handler and no global allocator that builds
//! a policy, installs a θ and evaluates it: it links only if `learner` and everything it
//! depends on need neither std (a second `panic_impl` would clash with the handler below) nor
//! an allocator (the link would ask for a global one).
#![no_std]

use learner::{LearnerConstraints, Policy, SolverSettings, Theta};

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    loop {}
}

/// u = h_θ(s) for a one-input, two-feature policy in the box [−1, 1]: 0 when optimal, 1 when
/// not, 2 when set-up failed. `s` has 2 entries, `u` 1.
///
/// # Safety
/// `s` points to 2 readable f64, `u` to 1 writable f64.
#[no_mangle]
pub unsafe extern "C" fn mimic_learner_evaluate(s: *const f64, u: *mut f64) -> u32 {
    let Ok(mut constraints) = LearnerConstraints::new(1, 2) else { return 2 };
    if constraints.add_input_box(Some(&[-1.0]), Some(&[1.0])).is_err() {
        return 2;
    }
    let Ok(theta) = Theta::new(&[[1.0], [0.5]], &[[2.0]]) else { return 2 };
    let mut policy = Policy::new(constraints, SolverSettings::default());
    if policy.set_theta(&theta).is_err() {
        return 2;
    }
    // SAFETY: the caller's contract.
    let (s, u) = unsafe { (core::slice::from_raw_parts(s, 2), core::slice::from_raw_parts_mut(u, 1)) };
    u32::from(!policy.evaluate(s, u).status.is_optimal())
}
