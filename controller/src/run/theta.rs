//! θ staging off the tick: the θ messages waiting are validated and factorized into the
//! standby policy, and the refused ones counted by reason.

use crate::learned::LearnedController;
use ipc::messages::{MessageError, ThetaMsg};
use ipc::refusal::{Refusal, RefusalCounts};
use ipc::Subscriber;

/// Validates a received θ (θ ∈ Θ, [`ThetaMsg::to_theta`]) and stages it with its version.
///
/// # Errors
/// The reason for the report and the message for the log; the θ in use is untouched.
fn stage_received(controller: &mut LearnedController, msg: &ThetaMsg) -> Result<(), (Refusal, String)> {
    let theta = msg.to_theta().map_err(|e| (Refusal::from(&e), e.to_string()))?;
    controller.stage_theta(&theta, msg.version()).map_err(|e| {
        let reason = match e {
            crate::learned::StageError::VersionNotIncreasing { .. } => Refusal::VersionNotIncreasing,
            crate::learned::StageError::Policy(_) => Refusal::PolicyRefused,
        };
        (reason, e.to_string())
    })
}

/// What to do about a refusal a user can fix: a θ of another decision dimension m·H comes from
/// a trainer with another learner horizon.
fn hint(failure: &ipc::ReceiveFailure) -> &'static str {
    match failure {
        ipc::ReceiveFailure::Invalid { error: MessageError::Dimension { what: "theta.q", .. }, .. } => {
            " (θ's decision dimension is m·H: the trainer's learner horizon is not this controller's; give both the \
             same learner.horizon or --horizon)"
        }
        _ => "",
    }
}

/// Reads the θ messages waiting, in arrival order (two publishers may interleave: the trainer
/// and a push), until none is left or one fails to be received (the rest wait for the next
/// call). Each valid one is staged, so the newest valid one ends up staged (the strict tracker
/// refuses versions that go back, and only a staged θ sets the version the next must be above);
/// each refused one is counted by reason in `rejected` and
/// logged with the version kept. Returns the publish stamp of the last θ staged. Off the tick
/// (validation is an eigenvalue decomposition, staging a factorization).
pub(crate) fn stage_waiting_thetas(
    thetas: &mut Subscriber<ThetaMsg>,
    controller: &mut LearnedController,
    rejected: &mut RefusalCounts,
) -> Option<u64> {
    let mut staged_publish_ns = None;
    loop {
        match thetas.oldest() {
            Ok(Some(msg)) => {
                let version = msg.version();
                match stage_received(controller, &msg) {
                    Ok(()) => {
                        let header = msg.header;
                        drop(msg);
                        thetas.confirm(&header);
                        staged_publish_ns = Some(header.publish_ns);
                        log::debug!("θ version {version} staged");
                    }
                    Err((refusal, reason)) => {
                        rejected.add(refusal);
                        log::warn!("θ version {version} rejected: {reason}; keeping version {}", controller.version());
                    }
                }
            }
            Ok(None) => return staged_publish_ns,
            Err(failure) => {
                rejected.add(Refusal::from(&failure));
                log::warn!("θ message rejected: {failure}{}; keeping version {}", hint(&failure), controller.version());
                return staged_publish_ns;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_theta_of_another_decision_dimension_is_explained_by_the_horizon_and_others_are_not() {
        let dimension = |what| ipc::ReceiveFailure::Invalid {
            sequence: 3,
            error: MessageError::Dimension { what, found: 10, expected: 1, capacity: 32 },
        };
        assert!(hint(&dimension("theta.q")).contains("learner horizon"));
        assert_eq!(hint(&dimension("theta.n_s")), "");
    }
}
