//! `/metrics` in the Prometheus text format (`prometheus-client`). Each
//! scrape builds a registry from the lossless counters, the latency
//! histogram and the newest live frame, so nothing is counted twice and
//! the loop does no work for it.
//!
//! | metric | from |
//! |---|---|
//! | `hirad_step_latency_seconds` (histogram) | every step's latency, last state published (lockstep; the tick on a wall clock) -> last command out |
//! | `hirad_deadline_misses_total` | steps over the deadline |
//! | `hirad_tasks_completed_total` | the step hook's count |
//! | `hirad_agvs{state}` | newest frame: `moving`, `resting`, `held`, `fault` |
//! | `hirad_driver_up{driver}` | 1 while a driver is live |
//! | `hirad_frames_rejected_total{driver,reason}` | rejected frames, elements and states, by field |
//! | `hirad_inferences_total` | AGVs given to the macro policy |
//! | `hirad_network_rows_total` | of those, rows that ran its network |
//! | `hirad_steps_total` | control steps published |

use super::{LiveFrame, SiteInputs};
use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::{ConstCounter, Counter};
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use shm_types::state_flags;
use std::sync::atomic::Ordering;

type Labels = Vec<(String, String)>;

/// Buckets of the latency histogram: 10 us to ~1.3 s, doubling.
pub fn latency_buckets() -> impl Iterator<Item = f64> {
    prometheus_client::metrics::histogram::exponential_buckets(10e-6, 2.0, 18)
}

/// The text of one scrape.
pub fn render(frame: &LiveFrame, inputs: &SiteInputs) -> String {
    let c = &inputs.counters;
    let get = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    let mut r = Registry::default();
    r.register(
        "hirad_step_latency_seconds",
        "Step latency: last state frame in to last command frame out",
        inputs.latency.clone(),
    );
    for (name, help, v) in [
        (
            "hirad_deadline_misses",
            "Steps whose latency exceeded the deadline",
            &c.deadline_misses,
        ),
        (
            "hirad_tasks_completed",
            "Tasks completed (goals reached)",
            &c.tasks_completed,
        ),
        (
            "hirad_inferences",
            "AGVs given to the macro policy",
            &c.inferences,
        ),
        (
            "hirad_network_rows",
            "Rows of the macro policy that ran its network",
            &c.network_rows,
        ),
        ("hirad_steps", "Control steps published", &c.steps),
    ] {
        r.register(name, help, ConstCounter::new(get(v)));
    }
    let agvs = Family::<Labels, Gauge>::default();
    for (state, n) in agv_states(frame) {
        agvs.get_or_create(&vec![("state".into(), state.into())])
            .set(n as i64);
    }
    r.register("hirad_agvs", "AGVs by state in the newest frame", agvs);
    let up = Family::<Labels, Gauge>::default();
    for d in 0..inputs.link.drivers {
        up.get_or_create(&vec![("driver".into(), d.to_string())])
            .set(c.driver_up(d) as i64);
    }
    r.register("hirad_driver_up", "1 while the driver is live", up);
    let rejected = Family::<Labels, Counter>::default();
    for rj in c.all_rejections() {
        rejected
            .get_or_create(&vec![
                ("driver".into(), rj.driver.to_string()),
                ("reason".into(), rj.field),
            ])
            .inc_by(rj.count);
    }
    r.register(
        "hirad_frames_rejected",
        "Rejected frames, frame elements and states, by driver and field",
        rejected,
    );
    let mut out = String::new();
    // Writing to a String cannot fail.
    let _ = encode(&mut out, &r);
    out
}

/// AGVs moving, resting, held (driver lost or state rejected) and
/// reporting a fault, in `frame`.
pub fn agv_states(frame: &LiveFrame) -> [(&'static str, usize); 4] {
    let (mut moving, mut resting, mut held, mut fault) = (0, 0, 0, 0);
    for (s, &h) in frame.states.iter().zip(&frame.held) {
        if h {
            held += 1;
        } else if s.flags & state_flags::FAULT != 0 {
            fault += 1;
        } else if s.velocity > 0 {
            moving += 1;
        } else {
            resting += 1;
        }
    }
    [
        ("moving", moving),
        ("resting", resting),
        ("held", held),
        ("fault", fault),
    ]
}

pub(super) fn handle(req: tiny_http::Request, frame: &LiveFrame, inputs: &SiteInputs) {
    let resp = if req.url() == "/metrics" {
        tiny_http::Response::from_string(render(frame, inputs)).with_header(header(
            "Content-Type",
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        ))
    } else {
        tiny_http::Response::from_string("metrics are at /metrics\n").with_status_code(404)
    };
    // A client that went away is its own problem.
    let _ = req.respond(resp);
}

pub(super) fn header(k: &str, v: &str) -> tiny_http::Header {
    tiny_http::Header::from_bytes(k.as_bytes(), v.as_bytes()).expect("static header")
}
