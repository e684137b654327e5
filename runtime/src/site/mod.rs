//! What a site watches while the controller runs: the live view with its
//! operator buttons (`--web ADDR`) and Prometheus metrics (`--metrics
//! ADDR`), served by one non-real-time thread.
//!
//! The loop never serves anything. After each step's window it offers the
//! fleet's states to a triple buffer ([`LiveTx::offer`]: a copy into a
//! buffer sized at start-up; the reader always takes the newest);
//! the site thread reads the newest frame, the lossless [`Counters`] and
//! the latency histogram the telemetry thread fills. Operator buttons go
//! through the operator service like `hirad operator` does, so the page
//! shows the controller's own answer or refusal.
//!
//! Routes of the web address: `/` the viewer page in live mode
//! (`viewer.html`, the same page `agv-sim view` writes for replays),
//! `/map.json` (size and obstacles), `/live.json` (newest frame and
//! totals), `POST /operator?op=NAME&target=ID`. The metrics address
//! serves `/metrics` ([`metrics`]).

mod metrics;
mod web;

use super::counters::Counters;
use hr_model::map::CoarseMap;
use prometheus_client::metrics::histogram::Histogram;
use shm_types::AgvState;
use shm_types::link::LinkConfig;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// The viewer page: replays (`agv-sim view` fills META and DATA) and the
/// live view (served with META `{"live": true}`).
pub const VIEWER_PAGE: &str = include_str!("viewer.html");

/// The viewer page's byte per AGV: heading | velocity mode << 2 | fault
/// << 5 (replays and live frames alike).
#[inline]
pub fn viewer_meta(heading: u8, velocity_mode: u8, fault: bool) -> u8 {
    (heading & 3) | (velocity_mode & 7) << 2 | (fault as u8) << 5
}

/// An empty step-latency histogram with the buckets `/metrics` serves.
pub fn latency_histogram() -> Histogram {
    Histogram::new(metrics::latency_buckets())
}

/// One frame of the fleet as the loop last published it.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveFrame {
    /// HR-step of the states.
    pub step: u64,
    /// That step's latency, us.
    pub latency_us: u64,
    /// One state per AGV.
    pub states: Vec<AgvState>,
    /// AGVs held as obstacles (driver lost, state rejected).
    pub held: Vec<bool>,
}

/// The loop's end of the live feed.
pub struct LiveTx {
    input: triple_buffer::Input<LiveFrame>,
}

impl LiveTx {
    /// Copies the step's fleet into the buffer and publishes it as the
    /// newest frame (the reader always gets the latest; older unread ones
    /// are overwritten). No allocation: the buffers hold `agents` states
    /// from the start; a copy is 40 bytes per AGV.
    #[inline]
    pub fn offer(&mut self, step: u64, latency_us: u64, states: &[AgvState], held: &[bool]) {
        let f = self.input.input_buffer_mut();
        if f.states.len() != states.len() || f.held.len() != held.len() {
            return;
        }
        f.step = step;
        f.latency_us = latency_us;
        f.states.copy_from_slice(states);
        f.held.copy_from_slice(held);
        self.input.publish();
    }
}

/// Errors of [`Site::start`].
#[derive(Debug, thiserror::Error)]
pub enum SiteError {
    /// The address could not be bound.
    #[error("--{what} {addr}: {reason}")]
    Bind {
        /// `web` or `metrics`.
        what: &'static str,
        /// The address.
        addr: SocketAddr,
        /// The cause.
        reason: String,
    },
}

/// The running site thread.
pub struct Site {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// What the site thread serves from.
pub struct SiteInputs {
    /// The run's link (fleet, drivers, prefix for the operator service).
    pub link: LinkConfig,
    /// The static map.
    pub map: CoarseMap,
    /// Deadline of a step, us.
    pub deadline_us: u64,
    /// Lossless totals of the loop.
    pub counters: Arc<Counters>,
    /// Step latency, seconds (filled by the telemetry thread).
    pub latency: Histogram,
}

impl Site {
    /// Binds `web` and `metrics` (either may be absent) and starts the
    /// thread; returns the loop's end of the live feed.
    pub fn start(
        web: Option<SocketAddr>,
        metrics: Option<SocketAddr>,
        inputs: SiteInputs,
    ) -> Result<(Site, LiveTx), SiteError> {
        let bind = |what, addr: SocketAddr| {
            tiny_http::Server::http(addr).map_err(|e| SiteError::Bind {
                what,
                addr,
                reason: e.to_string(),
            })
        };
        let web = web.map(|a| bind("web", a)).transpose()?;
        let metrics = metrics.map(|a| bind("metrics", a)).transpose()?;
        let n = inputs.link.agents;
        let blank = LiveFrame {
            step: 0,
            latency_us: 0,
            states: vec![AgvState::default(); n],
            held: vec![false; n],
        };
        let (input, output) = triple_buffer::TripleBuffer::new(&blank).split();
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = stop.clone();
        let thread = std::thread::Builder::new()
            .name("hirad-site".into())
            .spawn(move || serve(web, metrics, inputs, output, &stopping))
            .expect("spawning the site thread");
        Ok((
            Site {
                stop,
                thread: Some(thread),
            },
            LiveTx { input },
        ))
    }
}

impl Drop for Site {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn serve(
    web: Option<tiny_http::Server>,
    metrics: Option<tiny_http::Server>,
    inputs: SiteInputs,
    mut live: triple_buffer::Output<LiveFrame>,
    stop: &AtomicBool,
) {
    let mut pages = web::Web::new(&inputs);
    while !stop.load(Ordering::Relaxed) {
        let mut idle = true;
        if let Some(s) = &web {
            while let Ok(Some(req)) = s.try_recv() {
                idle = false;
                pages.handle(req, live.read(), &inputs);
            }
        }
        if let Some(s) = &metrics {
            while let Ok(Some(req)) = s.try_recv() {
                idle = false;
                metrics::handle(req, live.read(), &inputs);
            }
        }
        if idle {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}
