use super::*;
use crate::telemetry;
use shm_types::{FrameHeader, PROTOCOL_VERSION};

/// Driver 0's frame (AGVs 0..2 of a fleet of 4) for `step`.
fn frame(step: u64) -> (FrameHeader, Vec<AgvState>) {
    let header = FrameHeader {
        protocol_version: PROTOCOL_VERSION,
        driver_id: 0,
        step,
        count: 2,
        reserved: 0,
        sent_ns: 0,
        peer_ns: 0,
    };
    let states = (0..2)
        .map(|i| AgvState {
            agv_id: i,
            step,
            ..AgvState::default()
        })
        .collect();
    (header, states)
}

fn fleet(clock: Clock) -> Collector {
    let cfg = RuntimeConfig::builder(4, 2).clock(clock).build().unwrap();
    Collector::new(&cfg)
}

fn offer(
    f: &mut Collector,
    t: u64,
    step: u64,
    tel: &mut TelemetryTx,
) -> Result<Accepted, FrameFault> {
    let (h, p) = frame(step);
    f.accept(0, t, &h, &p, tel)
}

/// The loop stepped: collecting `t`, whose commands just went out.
fn next_step(f: &mut Collector, t: u64) {
    f.slots[0].fresh = false;
    f.collecting = Some(t);
    f.collecting_since = Instant::now();
}

#[test]
fn lockstep_repeat_long_after_the_commands_went_out_is_a_retransmit() {
    let (mut tel, h) = telemetry::start(64, 2, false);
    let mut f = fleet(Clock::Lockstep);
    assert_eq!(offer(&mut f, 4, 4, &mut tel), Ok(Accepted::Used));
    assert_eq!(offer(&mut f, 4, 4, &mut tel), Ok(Accepted::Repeat), "fresh");
    next_step(&mut f, 5);
    // A duplicate, or a heartbeat that crossed the commands: ignored.
    assert_eq!(offer(&mut f, 5, 4, &mut tel), Ok(Accepted::Repeat));
    f.collecting_since -= RESEND_AFTER;
    assert_eq!(offer(&mut f, 5, 4, &mut tel), Ok(Accepted::Resend));
    assert_eq!(
        offer(&mut f, 5, 4, &mut tel),
        Ok(Accepted::Repeat),
        "rate limit"
    );
    f.slots[0].resent_at = f.slots[0].resent_at.map(|r| r - RESEND_AFTER);
    assert_eq!(offer(&mut f, 5, 4, &mut tel), Ok(Accepted::Resend));
    assert_eq!(offer(&mut f, 5, 5, &mut tel), Ok(Accepted::Used));
    assert_eq!(offer(&mut f, 5, 5, &mut tel), Ok(Accepted::Repeat));
    assert!(f.slots[0].fresh && f.slots[0].last_step == Some(5));
    tel.finish();
    h.join().unwrap();
}

#[test]
fn wall_clock_ignores_repeats_without_retransmitting() {
    let (mut tel, h) = telemetry::start(64, 2, false);
    let mut f = fleet(Clock::WallClock {
        period: Duration::from_millis(100),
    });
    assert_eq!(offer(&mut f, 4, 4, &mut tel), Ok(Accepted::Used));
    next_step(&mut f, 5);
    f.collecting_since -= RESEND_AFTER;
    assert_eq!(offer(&mut f, 5, 4, &mut tel), Ok(Accepted::Repeat));
    tel.finish();
    h.join().unwrap();
}

#[test]
fn rejoined_driver_catching_up_is_ignored_not_a_fault() {
    let (mut tel, h) = telemetry::start(64, 2, false);
    let mut f = fleet(Clock::Lockstep);
    // Rejoins at step 10 with its frame of step 7.
    assert_eq!(offer(&mut f, 10, 7, &mut tel), Ok(Accepted::Used));
    assert_eq!(f.states[1].step, 10, "taken as current");
    next_step(&mut f, 11);
    // Answers to commands 8..=10, published while it was lost.
    assert_eq!(offer(&mut f, 11, 9, &mut tel), Ok(Accepted::Repeat));
    assert_eq!(offer(&mut f, 11, 10, &mut tel), Ok(Accepted::Repeat));
    assert_eq!(f.slots[0].last_step, Some(10));
    assert!(!f.slots[0].fresh, "catch-up frames are not step 11");
    // A repeat of the newest catch-up frame can still ask for step 11.
    f.collecting_since -= RESEND_AFTER;
    assert_eq!(offer(&mut f, 11, 10, &mut tel), Ok(Accepted::Resend));
    assert_eq!(offer(&mut f, 11, 11, &mut tel), Ok(Accepted::Used));
    next_step(&mut f, 12);
    assert_eq!(
        offer(&mut f, 12, 9, &mut tel),
        Err(FrameFault::StepUnexpected { got: 9, want: 12 }),
        "going back is still a fault"
    );
    tel.finish();
    h.join().unwrap();
}

#[test]
fn a_step_beyond_the_largest_is_refused_before_it_can_overflow() {
    let (mut tel, h) = telemetry::start(64, 2, false);
    let mut f = fleet(Clock::Lockstep);
    assert_eq!(
        offer(&mut f, 0, u64::MAX - 1, &mut tel),
        Err(FrameFault::StepOutOfRange { got: u64::MAX - 1 })
    );
    assert_eq!(f.slots[0].last_step, None, "nothing adopted");
    tel.finish();
    h.join().unwrap();
}

#[test]
fn start_up_adopts_the_step_most_agvs_agree_on() {
    let (mut tel, h) = telemetry::start(64, 3, false);
    let cfg = RuntimeConfig::builder(9, 3).build().unwrap();
    let mut f = Collector::new(&cfg);
    // Drivers 0 and 1 at steps 500 and 501 (a predecessor killed
    // mid-publish), driver 2 far ahead.
    for (d, step) in [(0usize, 500u64), (1, 501), (2, 1u64 << 40)] {
        f.slots[d].status = DriverStatus::Live;
        f.slots[d].last_step = Some(step);
    }
    assert_eq!(f.adopt_fleet_step(1_000, &mut tel), 501);
    assert_eq!(f.slots[2].status, DriverStatus::Lost);
    assert_eq!(f.slots[2].last_step, None);
    assert_eq!(f.lost_drivers(), vec![2]);
    let live = tel.counters();
    tel.finish();
    let r = h.join().unwrap();
    assert_eq!(live.rejected(2, "step_out_of_window"), 1);
    assert!(
        r.first_faults[0].contains("1099511627776"),
        "{:?}",
        r.first_faults
    );
}

#[test]
fn once_running_a_joining_driver_may_be_behind_never_ahead() {
    let (mut tel, h) = telemetry::start(64, 2, false);
    let mut f = fleet(Clock::Lockstep);
    f.running = true;
    assert_eq!(
        offer(&mut f, 10, 11, &mut tel),
        Err(FrameFault::StepAhead { got: 11, want: 10 })
    );
    assert_eq!(offer(&mut f, 10, 3, &mut tel), Ok(Accepted::Used));
    assert_eq!(f.states[0].step, 10, "restamped");
    tel.finish();
    h.join().unwrap();
}

#[test]
fn a_driver_whose_port_fails_is_lost_and_the_latency_clock_kept() {
    let (mut tel, h) = telemetry::start(64, 2, false);
    let mut f = fleet(Clock::Lockstep);
    for s in &mut f.slots {
        s.status = DriverStatus::Live;
    }
    let at = f.complete_at - Duration::from_millis(5);
    f.complete_at = at;
    f.lose_publisher(0, 7, &mut tel);
    assert_eq!(f.complete_at, at);
    assert_eq!(f.lost_drivers(), vec![0]);
    assert_eq!(f.live(), 1, "the other driver is still served");
    tel.finish();
    assert_eq!(h.join().unwrap().drivers_lost, 1);
}

#[test]
fn a_wait_for_one_driver_does_not_time_the_others_out() {
    let (mut tel, h) = telemetry::start(64, 2, false);
    let mut f = fleet(Clock::Lockstep);
    assert_eq!(offer(&mut f, 4, 4, &mut tel), Ok(Accepted::Used));
    // The loop waited 3 s on the other driver for step 4, then asked
    // for step 5 just now: driver 0 is not silent yet.
    f.slots[0].last_seen -= Duration::from_secs(3);
    next_step(&mut f, 5);
    f.check_timeouts(5, Duration::from_secs(2), &mut tel);
    assert_eq!(f.slots[0].status, DriverStatus::Live);
    f.collecting_since -= Duration::from_secs(3);
    f.check_timeouts(5, Duration::from_secs(2), &mut tel);
    assert_eq!(f.slots[0].status, DriverStatus::Lost, "silent since asked");
    tel.finish();
    h.join().unwrap();
}
