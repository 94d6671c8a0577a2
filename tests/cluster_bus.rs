//! The cluster transport (`cosma::cluster`) against a real `nats-server`,
//! one behaviour or failure mode per test, each with a server of its own on
//! loopback (see `common/nats.rs` for where the binary comes from and when
//! a test is skipped).

#[path = "common/nats.rs"]
mod nats;

use cosma::cluster::{Acquired, Bus, BusError, Claim, DecodeError, Location, Renewal, StateMessage, Stored};
use nats::NatsServer;
use std::time::{Duration, Instant};

fn state(run: &str, step: u32) -> StateMessage {
    StateMessage {
        component: "front rail".into(),
        run: run.into(),
        step,
        path: format!("/shared/{run}/d3plot"),
        location: Location::D3plotState { index: step },
        size: 4096,
    }
}

/// Short waits, so that redelivery and expiry take a second or two.
const FAST: &str = "ack_wait_ms = 700\nrequest_timeout_ms = 500\nlease_ttl_ms = 1500\n";

async fn bus(server: &NatsServer) -> Bus {
    Bus::connect(&server.cluster(FAST)).await.unwrap()
}

/// A plain client publishing `payload` on the states subject, as a peer
/// that does not use cosma's encoder would; gives the stream sequence.
async fn publish_raw(server: &NatsServer, bus: &Bus, payload: Vec<u8>) -> u64 {
    let client = async_nats::connect(server.url()).await.unwrap();
    let js = async_nats::jetstream::new(client);
    let ack = js.publish(bus.names().subject.clone(), payload.into()).await.unwrap().await.unwrap();
    ack.sequence
}

#[tokio::test]
async fn state_published_twice_is_delivered_once() {
    let Some(server) = NatsServer::start("state_published_twice_is_delivered_once") else { return };
    let bus = bus(&server).await;
    let s = state("run-1", 3);
    let first = bus.publish_state(&s).await.unwrap();
    let again = bus.publish_state(&s).await.unwrap();
    assert!(!first.duplicate);
    assert!(again.duplicate, "{again:?}");
    assert_eq!(again.sequence, first.sequence);

    let queue = bus.work_queue().await.unwrap();
    let d = queue.next(Duration::from_secs(2)).await.unwrap().expect("the state is delivered");
    assert_eq!((d.state(), d.sequence(), d.delivered()), (&s, first.sequence, 1));
    d.ack().await.unwrap();
    assert!(queue.next(Duration::from_millis(500)).await.unwrap().is_none(), "a second copy was delivered");
}

#[tokio::test]
async fn a_watcher_restarted_with_a_new_connection_publishes_nothing_twice() {
    let Some(server) = NatsServer::start("a_watcher_restarted_with_a_new_connection_publishes_nothing_twice") else {
        return;
    };
    let s = state("run-1", 4);
    let first = bus(&server).await.publish_state(&s).await.unwrap();
    // The watcher's process is gone; its successor scans again.
    let again = bus(&server).await.publish_state(&s).await.unwrap();
    assert_eq!((again.duplicate, again.sequence), (true, first.sequence));
}

#[tokio::test]
async fn unacked_state_is_redelivered_after_ack_wait() {
    let Some(server) = NatsServer::start("unacked_state_is_redelivered_after_ack_wait") else { return };
    let bus = bus(&server).await;
    let s = state("run-1", 5);
    bus.publish_state(&s).await.unwrap();
    let queue = bus.work_queue().await.unwrap();
    let first = queue.next(Duration::from_secs(2)).await.unwrap().unwrap();
    let taken = Instant::now();
    // Not acked: held by this worker until ack_wait passes.
    let second = queue.next(Duration::from_secs(5)).await.unwrap().expect("redelivered after ack_wait");
    let after = taken.elapsed();
    // `taken` is later than the delivery by the answer's way back: leave
    // room for a slow machine, but not for a redelivery without a wait.
    assert!(after >= Duration::from_millis(350), "redelivered after {after:?}, well before ack_wait (700 ms)");
    assert_eq!((second.state(), second.sequence(), second.delivered()), (&s, first.sequence(), 2));
    drop(first);
    second.ack().await.unwrap();
}

#[tokio::test]
async fn acked_state_is_not_redelivered() {
    let Some(server) = NatsServer::start("acked_state_is_not_redelivered") else { return };
    let bus = bus(&server).await;
    bus.publish_state(&state("run-1", 6)).await.unwrap();
    let queue = bus.work_queue().await.unwrap();
    queue.next(Duration::from_secs(2)).await.unwrap().unwrap().ack().await.unwrap();
    // Three ack waits (700 ms) later, still nothing.
    assert!(queue.next(Duration::from_millis(2100)).await.unwrap().is_none());
}

#[tokio::test]
async fn state_past_max_deliver_is_not_delivered_again() {
    let Some(server) = NatsServer::start("state_past_max_deliver_is_not_delivered_again") else { return };
    let bus = Bus::connect(&server.cluster(&format!("{FAST}max_deliver = 2\n"))).await.unwrap();
    bus.publish_state(&state("run-1", 8)).await.unwrap();
    let queue = bus.work_queue().await.unwrap();
    let first = queue.next(Duration::from_secs(2)).await.unwrap().unwrap();
    assert!(!first.is_last_attempt());
    let second = queue.next(Duration::from_secs(3)).await.unwrap().unwrap();
    assert_eq!(second.delivered(), 2);
    assert!(second.is_last_attempt());
    drop((first, second));
    assert!(queue.next(Duration::from_millis(2100)).await.unwrap().is_none(), "delivered a third time");
}

#[tokio::test]
async fn nak_redelivers_at_once() {
    let Some(server) = NatsServer::start("nak_redelivers_at_once") else { return };
    // A long ack wait, so that a redelivery that waited for it shows.
    let bus = Bus::connect(&server.cluster("ack_wait_ms = 10000\n")).await.unwrap();
    bus.publish_state(&state("run-1", 7)).await.unwrap();
    let queue = bus.work_queue().await.unwrap();
    let first = queue.next(Duration::from_secs(2)).await.unwrap().unwrap();
    let t = Instant::now();
    first.nak(None).await.unwrap();
    let second = queue.next(Duration::from_secs(12)).await.unwrap().unwrap();
    assert!(t.elapsed() < Duration::from_secs(5), "took {:?}: waited for ack_wait", t.elapsed());
    assert_eq!(second.delivered(), 2);
    second.ack().await.unwrap();
}

#[tokio::test]
async fn state_of_a_killed_worker_goes_to_another() {
    let Some(server) = NatsServer::start("state_of_a_killed_worker_goes_to_another") else { return };
    let s = state("run-2", 1);
    let sequence = {
        let worker = bus(&server).await;
        worker.publish_state(&s).await.unwrap();
        let queue = worker.work_queue().await.unwrap();
        let d = queue.next(Duration::from_secs(2)).await.unwrap().unwrap();
        d.sequence()
        // The worker dies mid-state: its connection, consumer and delivery
        // go without an ack.
    };
    let other = bus(&server).await;
    let queue = other.work_queue().await.unwrap();
    let d = queue.next(Duration::from_secs(5)).await.unwrap().expect("redelivered to the other worker");
    assert_eq!((d.state(), d.sequence(), d.delivered()), (&s, sequence, 2));
    d.ack().await.unwrap();
}

#[tokio::test]
async fn two_workers_share_the_queue_without_doubles() {
    let Some(server) = NatsServer::start("two_workers_share_the_queue_without_doubles") else { return };
    let (a, b) = (bus(&server).await, bus(&server).await);
    for step in 0..20 {
        a.publish_state(&state("run-3", step)).await.unwrap();
    }
    let (qa, qb) = (a.work_queue().await.unwrap(), b.work_queue().await.unwrap());
    let take = |q: cosma::cluster::WorkQueue| async move {
        let mut steps = Vec::new();
        while let Some(d) = q.next(Duration::from_millis(500)).await.unwrap() {
            steps.push(d.state().step);
            d.ack().await.unwrap();
        }
        steps
    };
    let (sa, sb) = tokio::join!(take(qa), take(qb));
    let mut all: Vec<u32> = sa.iter().chain(&sb).copied().collect();
    all.sort();
    assert_eq!(all, (0..20).collect::<Vec<_>>(), "a: {sa:?}, b: {sb:?}");
}

#[tokio::test]
async fn second_template_claimant_is_refused_and_sees_the_first_value() {
    let Some(server) = NatsServer::start("second_template_claimant_is_refused_and_sees_the_first_value") else {
        return;
    };
    let (first, second) = (bus(&server).await, bus(&server).await);
    let Claim::Won { revision } = first.claim_template("front rail", "worker-1").await.unwrap() else {
        panic!("the first claimant lost");
    };
    assert_eq!(second.claim_template("front rail", "worker-2").await.unwrap(), Claim::Taken);
    assert_eq!(second.template("front rail").await.unwrap(), None, "a claim was taken for the template");
    let waiting = tokio::spawn(async move { second.wait_template("front rail", Duration::from_secs(5)).await });
    tokio::time::sleep(Duration::from_millis(300)).await;
    first.put_template("front rail", revision, b"remeshed template").await.unwrap();
    let got = waiting.await.unwrap().unwrap();
    assert_eq!(&got[..], b"remeshed template");
}

/// A template of `len` bytes that no shift of itself equals.
fn big_template(len: usize) -> Vec<u8> {
    (0..len).map(|i| (i * 7 % 251) as u8).collect()
}

#[tokio::test]
async fn a_template_larger_than_a_message_is_written_in_chunks_and_read_back() {
    let Some(server) = NatsServer::start("a_template_larger_than_a_message_is_written_in_chunks_and_read_back") else {
        return;
    };
    let (first, second) = (bus(&server).await, bus(&server).await);
    let Claim::Won { revision } = first.claim_template("rail", "worker-1").await.unwrap() else { panic!() };
    // Past the server's 1 MiB max_payload: one value would be refused.
    let template = big_template(3 * 1024 * 1024 + 17);
    first.put_template("rail", revision, &template).await.unwrap();
    assert_eq!(second.wait_template("rail", Duration::from_secs(2)).await.unwrap(), template);
    assert_eq!(second.template("rail").await.unwrap().unwrap(), template);
}

#[tokio::test]
async fn a_chunked_template_whose_chunk_was_changed_is_refused() {
    let Some(server) = NatsServer::start("a_chunked_template_whose_chunk_was_changed_is_refused") else { return };
    let bus = bus(&server).await;
    let Claim::Won { revision } = bus.claim_template("rail", "worker-1").await.unwrap() else { panic!() };
    let template = big_template(600 * 1024);
    bus.put_template("rail", revision, &template).await.unwrap();
    // A stranger overwrites the second chunk with bytes of the same length.
    let js = async_nats::jetstream::new(async_nats::connect(server.url()).await.unwrap());
    let kv = js.get_key_value(bus.names().templates.clone()).await.unwrap();
    let chunk = format!("rail/{revision}/1");
    let mut changed = kv.get(&chunk).await.unwrap().unwrap().to_vec();
    changed[0] ^= 1;
    kv.put(&chunk, changed.into()).await.unwrap();
    match bus.template("rail").await {
        Err(e @ BusError::Value { .. }) => {
            assert_eq!(
                e.to_string(),
                "key rail in bucket cosma-templates does not hold a manifest matching its chunks"
            );
        }
        other => panic!("{other:?}"),
    }
    kv.put(&chunk, vec![0u8; 3].into()).await.unwrap();
    match bus.template("rail").await {
        Err(BusError::Value { key, .. }) => assert_eq!(key, chunk),
        other => panic!("{other:?}"),
    }
}

#[tokio::test]
async fn template_wait_names_the_claimant_when_it_times_out() {
    let Some(server) = NatsServer::start("template_wait_names_the_claimant_when_it_times_out") else { return };
    let bus = bus(&server).await;
    assert!(matches!(bus.claim_template("rail", "worker-1").await.unwrap(), Claim::Won { .. }));
    match bus.wait_template("rail", Duration::from_millis(300)).await {
        Err(BusError::TemplateWait { key, claimed_by, .. }) => {
            assert_eq!((key.as_str(), claimed_by.as_str()), ("rail", "worker-1"))
        }
        other => panic!("{other:?}"),
    }
}

#[tokio::test]
async fn claim_of_a_dead_claimant_is_taken_over_by_one_waiter() {
    let Some(server) = NatsServer::start("claim_of_a_dead_claimant_is_taken_over_by_one_waiter") else { return };
    let (dead, b, c) = (bus(&server).await, bus(&server).await, bus(&server).await);
    let Claim::Won { revision: first } = dead.claim_template("rail", "worker-1").await.unwrap() else { panic!() };
    // worker-1 dies while remeshing; the other two give up waiting.
    let stale = |r: Result<_, BusError>| match r {
        Err(BusError::TemplateWait { claimed_by, revision, .. }) => {
            assert_eq!(claimed_by, "worker-1");
            revision.expect("the claim's revision")
        }
        other => panic!("{other:?}"),
    };
    let (rb, rc) = tokio::join!(
        b.wait_template("rail", Duration::from_millis(200)),
        c.wait_template("rail", Duration::from_millis(200))
    );
    let (rb, rc) = (stale(rb), stale(rc));
    assert_eq!((rb, rc), (first, first));
    let (tb, tc) =
        tokio::join!(b.take_over_template("rail", "worker-2", rb), c.take_over_template("rail", "worker-3", rc));
    let (winner, revision) = match (tb.unwrap(), tc.unwrap()) {
        (Claim::Won { revision }, Claim::Taken) => (&b, revision),
        (Claim::Taken, Claim::Won { revision }) => (&c, revision),
        other => panic!("not exactly one winner: {other:?}"),
    };
    // Should the first claimant come back, its template is refused.
    assert!(matches!(dead.put_template("rail", first, b"late").await, Err(BusError::ClaimLost { .. })));
    winner.put_template("rail", revision, b"template").await.unwrap();
    assert_eq!(&b.wait_template("rail", Duration::from_secs(1)).await.unwrap()[..], b"template");
}

#[tokio::test]
async fn template_claim_taken_over_is_lost_for_its_first_holder() {
    let Some(server) = NatsServer::start("template_claim_taken_over_is_lost_for_its_first_holder") else { return };
    let bus = bus(&server).await;
    let Claim::Won { revision } = bus.claim_template("rail", "worker-1").await.unwrap() else { panic!() };
    bus.put_template("rail", revision, b"v1").await.unwrap();
    // The claim's revision is spent: a second write on it is refused.
    assert!(matches!(bus.put_template("rail", revision, b"v2").await, Err(BusError::ClaimLost { .. })));
    assert_eq!(&bus.template("rail").await.unwrap().unwrap()[..], b"v1");
}

#[tokio::test]
async fn latents_written_twice_are_stored_once() {
    let Some(server) = NatsServer::start("latents_written_twice_are_stored_once") else { return };
    let bus = bus(&server).await;
    let z = [1u8, 2, 3, 4];
    let Stored::New { revision } = bus.put_latents("front rail", "run.1", 12, &z).await.unwrap() else {
        panic!("the first write was not new");
    };
    // A redelivered state, encoded again.
    assert_eq!(bus.put_latents("front rail", "run.1", 12, &z).await.unwrap(), Stored::AlreadyThere { revision });
    assert_eq!(&bus.latents("front rail", "run.1", 12).await.unwrap().unwrap()[..], &z);
    assert_eq!(bus.latents("front rail", "run.1", 13).await.unwrap(), None);
}

#[tokio::test]
async fn latents_written_again_with_other_bytes_are_refused() {
    let Some(server) = NatsServer::start("latents_written_again_with_other_bytes_are_refused") else { return };
    let bus = bus(&server).await;
    bus.put_latents("rail", "run-1", 0, &[1, 2]).await.unwrap();
    match bus.put_latents("rail", "run-1", 0, &[1, 3]).await {
        Err(e @ BusError::LatentsDiffer { .. }) => {
            assert_eq!(
                e.to_string(),
                "key rail/run-1/0 in bucket cosma-latents holds other latents than the ones written again"
            )
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(&bus.latents("rail", "run-1", 0).await.unwrap().unwrap()[..], &[1, 2]);
}

#[tokio::test]
async fn lease_is_not_taken_while_renewed() {
    let Some(server) = NatsServer::start("lease_is_not_taken_while_renewed") else { return };
    let (a, b) = (bus(&server).await, bus(&server).await);
    let Acquired::Held(mut lease) = a.acquire_lease("analyst", "node-a:1").await.unwrap() else { panic!() };
    // Three lifetimes (1.5 s), renewed every 300 ms.
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(4500) {
        match b.acquire_lease("analyst", "node-b:1").await.unwrap() {
            Acquired::HeldBy { holder } => assert_eq!(holder, "node-a:1"),
            Acquired::Held(_) => panic!("taken after {:?} although renewed", start.elapsed()),
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(a.renew_lease(&mut lease).await.unwrap(), Renewal::Renewed);
    }
}

#[tokio::test]
async fn lease_is_taken_after_the_ttl_once_its_holder_stops_renewing() {
    let Some(server) = NatsServer::start("lease_is_taken_after_the_ttl_once_its_holder_stops_renewing") else {
        return;
    };
    let (a, b) = (bus(&server).await, bus(&server).await);
    let Acquired::Held(mut old) = a.acquire_lease("analyst", "node-a:1").await.unwrap() else { panic!() };
    let written = Instant::now();
    let new = loop {
        match b.acquire_lease("analyst", "node-b:1").await.unwrap() {
            Acquired::Held(lease) => break lease,
            Acquired::HeldBy { holder } => assert_eq!(holder, "node-a:1"),
        }
        assert!(written.elapsed() < Duration::from_secs(10), "not taken over after 10 s (lifetime 1.5 s)");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let after = written.elapsed();
    // `written` is later than the server's write by the answer's way back.
    assert!(after >= Duration::from_millis(1000), "taken after {after:?}, well within the 1.5 s lifetime");
    assert_eq!(new.holder(), "node-b:1");
    // The old holder's clock says it is gone before it asks.
    assert_eq!(a.renew_lease(&mut old).await.unwrap(), Renewal::Lapsed);
}

#[tokio::test]
async fn lease_renewal_with_a_stale_revision_is_refused() {
    let Some(server) = NatsServer::start("lease_renewal_with_a_stale_revision_is_refused") else { return };
    let a = bus(&server).await;
    let Acquired::Held(mut lease) = a.acquire_lease("analyst", "node-a:1").await.unwrap() else { panic!() };
    let mut stale = lease.clone();
    assert_eq!(a.renew_lease(&mut lease).await.unwrap(), Renewal::Renewed);
    assert!(lease.revision() > stale.revision());
    assert_eq!(a.renew_lease(&mut stale).await.unwrap(), Renewal::Refused);
    // The refused copy changed nothing: the lease is still renewable.
    assert_eq!(a.renew_lease(&mut lease).await.unwrap(), Renewal::Renewed);
}

#[tokio::test]
async fn lease_key_written_by_a_stranger_is_held_by_an_unreadable_holder() {
    let Some(server) = NatsServer::start("lease_key_written_by_a_stranger_is_held_by_an_unreadable_holder") else {
        return;
    };
    let bus = bus(&server).await;
    let client = async_nats::connect(server.url()).await.unwrap();
    let kv = async_nats::jetstream::new(client).get_key_value(bus.names().lease.clone()).await.unwrap();
    // Longer than a holder id: the bucket refuses it.
    assert!(kv.put("analyst", vec![b'x'; 200].into()).await.is_err());
    kv.put("analyst", "not a holder\n".into()).await.unwrap();
    match bus.acquire_lease("analyst", "node-a:1").await.unwrap() {
        Acquired::HeldBy { holder } => assert_eq!(holder, "<not a cosma holder id>"),
        Acquired::Held(_) => panic!("took a lease someone else wrote"),
    }
}

#[tokio::test]
async fn released_lease_is_taken_at_once() {
    let Some(server) = NatsServer::start("released_lease_is_taken_at_once") else { return };
    let (a, b) = (bus(&server).await, bus(&server).await);
    let Acquired::Held(lease) = a.acquire_lease("analyst", "node-a:1").await.unwrap() else { panic!() };
    a.release_lease(lease).await.unwrap();
    assert!(matches!(b.acquire_lease("analyst", "node-b:1").await.unwrap(), Acquired::Held(_)));
}

#[tokio::test]
async fn server_restart_keeps_states_and_values_and_clients_go_on() {
    let Some(mut server) = NatsServer::start("server_restart_keeps_states_and_values_and_clients_go_on") else {
        return;
    };
    let bus = bus(&server).await;
    for step in 0..3 {
        bus.publish_state(&state("run-4", step)).await.unwrap();
    }
    let Stored::New { revision: latents } = bus.put_latents("rail", "run-4", 0, b"z0").await.unwrap() else { panic!() };
    let Claim::Won { revision } = bus.claim_template("rail", "worker-1").await.unwrap() else { panic!() };
    bus.put_template("rail", revision, b"template").await.unwrap();

    server.restart();

    // The same client reconnects by itself: publishing goes on once it has.
    let start = Instant::now();
    loop {
        match bus.publish_state(&state("run-4", 3)).await {
            Ok(p) => {
                assert!(!p.duplicate);
                break;
            }
            Err(e) => assert!(start.elapsed() < Duration::from_secs(20), "no reconnection after 20 s: {e}"),
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(bus.is_connected());
    // Published before the restart, still there; a published state is not
    // taken twice.
    assert!(bus.publish_state(&state("run-4", 0)).await.unwrap().duplicate);
    let fresh = Bus::connect(&server.cluster(FAST)).await.unwrap();
    let queue = fresh.work_queue().await.unwrap();
    let mut steps = Vec::new();
    while let Some(d) = queue.next(Duration::from_millis(500)).await.unwrap() {
        steps.push(d.state().step);
        d.ack().await.unwrap();
    }
    assert_eq!(steps, [0, 1, 2, 3]);
    assert_eq!(&fresh.latents("rail", "run-4", 0).await.unwrap().unwrap()[..], b"z0");
    assert_eq!(&fresh.template("rail").await.unwrap().unwrap()[..], b"template");
    assert_eq!(bus.put_latents("rail", "run-4", 0, b"z0").await.unwrap(), Stored::AlreadyThere { revision: latents });
}

#[tokio::test]
async fn malformed_message_is_terminated_naming_its_sequence() {
    let Some(server) = NatsServer::start("malformed_message_is_terminated_naming_its_sequence") else { return };
    let bus = bus(&server).await;
    let queue = bus.work_queue().await.unwrap();
    let sequence = publish_raw(&server, &bus, b"{\"v\":1,\"state\":{\"run\":\"SECRET\"}}".to_vec()).await;
    match queue.next(Duration::from_secs(2)).await {
        Err(e @ BusError::Terminated { error: DecodeError::Malformed { .. }, .. }) => {
            let text = e.to_string();
            assert!(text.contains(&format!("message at stream sequence {sequence} is not a state message")), "{text}");
            assert!(text.ends_with("; terminated") && !text.contains("SECRET"), "{text}");
            assert!(e.is_message_fault());
        }
        other => panic!("{:?}", other.map(|d| d.map(|d| d.sequence()))),
    }
    // Not delivered again, even after ack_wait; the queue goes on.
    assert!(queue.next(Duration::from_millis(1500)).await.unwrap().is_none());
    bus.publish_state(&state("run-5", 1)).await.unwrap();
    let d = queue.next(Duration::from_secs(2)).await.unwrap().unwrap();
    assert_eq!(d.state().run, "run-5");
    d.ack().await.unwrap();
}

#[tokio::test]
async fn oversized_message_is_terminated_naming_its_sequence() {
    let Some(server) = NatsServer::start("oversized_message_is_terminated_naming_its_sequence") else { return };
    let bus = bus(&server).await;
    let queue = bus.work_queue().await.unwrap();
    let len = cosma::cluster::state::MAX_STATE_BYTES + 1;
    let sequence = publish_raw(&server, &bus, vec![b'x'; len]).await;
    match queue.next(Duration::from_secs(2)).await {
        Err(BusError::Terminated { error, .. }) => {
            assert_eq!(error, DecodeError::TooLarge { sequence, len, max: len - 1 })
        }
        other => panic!("{:?}", other.map(|d| d.map(|d| d.sequence()))),
    }
    assert!(queue.next(Duration::from_millis(1500)).await.unwrap().is_none());
}

#[tokio::test]
async fn message_past_the_stream_limit_is_refused_at_publication() {
    let Some(server) = NatsServer::start("message_past_the_stream_limit_is_refused_at_publication") else { return };
    let bus = bus(&server).await;
    let client = async_nats::connect(server.url()).await.unwrap();
    let js = async_nats::jetstream::new(client);
    let big = vec![b'x'; 64 * 1024];
    let refused = match js.publish(bus.names().subject.clone(), big.into()).await {
        Err(_) => true,
        Ok(ack) => ack.await.is_err(),
    };
    assert!(refused, "the stream took a 64 KiB message");
}

#[tokio::test]
async fn an_existing_stream_that_is_no_work_queue_is_refused_by_name() {
    let Some(server) = NatsServer::start("an_existing_stream_that_is_no_work_queue_is_refused_by_name") else {
        return;
    };
    let client = async_nats::connect(server.url()).await.unwrap();
    let js = async_nats::jetstream::new(client);
    js.create_stream(async_nats::jetstream::stream::Config {
        name: "cosma-states".into(),
        subjects: vec!["cosma.states".into()],
        ..Default::default()
    })
    .await
    .unwrap();
    match Bus::connect(&server.cluster(FAST)).await {
        Err(e @ BusError::WrongStream { .. }) => assert!(
            e.to_string().starts_with("stream cosma-states exists but has Limits retention, not a work queue"),
            "{e}"
        ),
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("bound to a stream that is no work queue"),
    }
}

#[tokio::test]
async fn connecting_to_a_silent_peer_times_out() {
    // A peer that accepts connections and never speaks: no server needed.
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap();
    let _peer = tokio::spawn(async move {
        let mut held = Vec::new();
        while let Ok((socket, _)) = listener.accept().await {
            held.push(socket);
        }
    });
    let text = format!("[cluster]\nservers = [\"nats://{address}\"]\nconnect_timeout_ms = 300\n");
    let settings = cosma::config::Config::from_toml_str(&text, "test").unwrap().cluster.unwrap();
    let start = Instant::now();
    let e = match Bus::connect(&settings).await {
        Err(e) => e,
        Ok(_) => panic!("connected to a silent peer"),
    };
    assert!(start.elapsed() < Duration::from_secs(3), "gave up after {:?}", start.elapsed());
    let text = e.to_string();
    assert!(text.contains(&address.to_string()), "{text}");
}

#[test]
fn bench_bus_prints_the_transport_figures_against_a_server() {
    let Some(server) = NatsServer::start("bench_bus_prints_the_transport_figures_against_a_server") else { return };
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cosma"))
        .args(["bench", "bus", "--url", &server.url(), "--states", "60", "--serial", "20", "--window", "8"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    for line in ["publish one at a time: p50", "publish, 8 in flight:", "take + ack, 2 consumers:", "latents of 4600 B"]
    {
        assert!(text.contains(line), "no {line:?} in:\n{text}");
    }
}
