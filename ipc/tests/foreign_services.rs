//! A service that another process created first, with other settings than mimic's, is refused
//! when mimic opens it, with an error naming the service and the setting: iceoryx2 itself only
//! asks that an existing service offers *at least* what is requested, so a state service created
//! with room for four publishers would let a second plant in.
//!
//! The foreign process is played by this test with plain iceoryx2, both with mimic's service
//! variant and with iceoryx2's own `ipc::Service` (which shares its static service files with
//! mimic's variant, so it is the same service for the publish-subscribe part).

use ::ipc::messages::{SequenceTracker, StateDims, StateMsg};
use ::ipc::{create_node, IpcError, IpcNode, IpcService, Namespace, Publisher, Subscriber, Topic, Waiter};
use iceoryx2::node::NodeBuilder;
use iceoryx2::prelude::{ipc, ServiceName};

const STATE_DIMS: StateDims = StateDims { n: 2, ny: 1 };

fn subscribe(node: &IpcNode, ns: &Namespace) -> Result<Subscriber<StateMsg>, IpcError> {
    Subscriber::<StateMsg>::create(node, ns, 4, STATE_DIMS, SequenceTracker::allowing_restarts("state"))
}

/// Asserts that `result` is the refusal of `service` for `field`, and that the message says so.
fn assert_refused<T: std::fmt::Debug>(result: Result<T, IpcError>, service: &str, field: &str) {
    match result {
        Err(e @ IpcError::ForeignSettings { .. }) => {
            let text = e.to_string();
            assert!(text.contains(service) && text.contains(field), "{text}");
            assert!(text.contains("another process created it") && text.contains("--namespace"), "{text}");
        }
        other => panic!("expected a refusal of {service} for {field}, got {other:?}"),
    }
}

/// The state service as a foreign process would create it: mimic's settings but four publishers.
macro_rules! create_loose_state_service {
    ($variant:ty, $ns:expr) => {{
        let qos = Topic::State.qos();
        let node = NodeBuilder::new().config(&::ipc::config()).create::<$variant>().unwrap();
        let name = ServiceName::new(&$ns.service_name(Topic::State)).unwrap();
        let service = node
            .service_builder(&name)
            .publish_subscribe::<StateMsg>()
            .history_size(qos.history_size)
            .subscriber_max_buffer_size(qos.subscriber_max_buffer_size)
            .subscriber_max_borrowed_samples(qos.subscriber_max_borrowed_samples)
            .enable_safe_overflow(true)
            .max_publishers(4)
            .max_subscribers(qos.max_subscribers)
            .max_nodes(qos.max_nodes)
            .create()
            .unwrap();
        (node, service)
    }};
}

#[test]
fn a_state_service_created_with_four_publishers_is_refused_naming_max_publishers() {
    let ns = Namespace::unique("foreign").unwrap();
    let _foreign = create_loose_state_service!(IpcService, ns);
    let (node, _) = create_node(&ns, "plant").unwrap();
    let service = ns.service_name(Topic::State);
    assert_refused(Publisher::<StateMsg>::create(&node, &ns), &service, "max_publishers");
    assert_refused(subscribe(&node, &ns), &service, "max_publishers");
}

#[test]
fn the_same_service_created_by_a_plain_iceoryx2_ipc_process_is_refused_too() {
    let ns = Namespace::unique("foreign-ipc").unwrap();
    let _foreign = create_loose_state_service!(ipc::Service, ns);
    let (node, _) = create_node(&ns, "controller").unwrap();
    assert_refused(subscribe(&node, &ns), &ns.service_name(Topic::State), "max_publishers");
}

#[test]
fn an_event_service_created_with_more_listeners_is_refused_naming_max_listeners() {
    let ns = Namespace::unique("foreign-event").unwrap();
    let qos = Topic::State.qos();
    let foreign = NodeBuilder::new().config(&::ipc::config()).create::<IpcService>().unwrap();
    let _event = foreign
        .service_builder(&ServiceName::new(&ns.event_service_name(Topic::State)).unwrap())
        .event()
        .max_notifiers(qos.max_notifiers)
        .max_listeners(qos.max_listeners * 2)
        .max_nodes(qos.max_nodes)
        .event_id_max_value(qos.event_id_max_value)
        .create()
        .unwrap();
    let (node, _) = create_node(&ns, "plant").unwrap();
    // The publish-subscribe service is mimic's own; its event service is not.
    assert_refused(Publisher::<StateMsg>::create(&node, &ns), &ns.event_service_name(Topic::State), "max_listeners");
    assert_refused(Waiter::create(&node, &ns, Topic::State), &ns.event_service_name(Topic::State), "max_listeners");
}

#[test]
fn a_state_service_with_another_payload_type_is_refused_naming_the_service_and_the_type() {
    let ns = Namespace::unique("foreign-type").unwrap();
    let foreign = NodeBuilder::new().config(&::ipc::config()).create::<IpcService>().unwrap();
    let _service = foreign
        .service_builder(&ServiceName::new(&ns.service_name(Topic::State)).unwrap())
        .publish_subscribe::<u64>()
        .create()
        .unwrap();
    let (node, _) = create_node(&ns, "controller").unwrap();
    let err = subscribe(&node, &ns).unwrap_err().to_string();
    assert!(err.contains(&ns.service_name(Topic::State)), "{err}");
    assert!(err.contains("IncompatibleTypes") && err.contains("another payload type"), "{err}");
}

#[test]
fn services_that_mimic_created_itself_are_accepted_by_every_other_mimic_process() {
    let ns = Namespace::unique("own").unwrap();
    let (plant, _) = create_node(&ns, "plant").unwrap();
    let (controller, _) = create_node(&ns, "controller").unwrap();
    let _publisher = Publisher::<StateMsg>::create(&plant, &ns).unwrap();
    let _waiter = Waiter::create(&controller, &ns, Topic::State).unwrap();
    let _subscriber = subscribe(&controller, &ns).unwrap();
}
