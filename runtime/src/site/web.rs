//! The live view's routes: the viewer page in live mode, the map, the
//! newest frame, and operator requests through the operator service.

use super::metrics::{agv_states, header};
use super::{LiveFrame, SiteInputs, VIEWER_PAGE, viewer_meta};
use shm_types::link::operator::{OperatorClient, OperatorRequestError};
use shm_types::{operator_op, state_flags};
use std::sync::atomic::Ordering;
use std::time::Duration;

/// How long a button waits for the controller's answer.
const OPERATOR_TIMEOUT: Duration = Duration::from_secs(2);

/// Operations a button may ask for, by the name the page sends.
const OPS: [(&str, u8); 8] = [
    ("pause", operator_op::PAUSE),
    ("resume", operator_op::RESUME),
    ("pause_all", operator_op::PAUSE_ALL),
    ("resume_all", operator_op::RESUME_ALL),
    ("block", operator_op::BLOCK_GRID),
    ("unblock", operator_op::UNBLOCK_GRID),
    ("out_of_service", operator_op::OUT_OF_SERVICE),
    ("in_service", operator_op::IN_SERVICE),
];

pub(super) struct Web {
    page: String,
    map_json: String,
    /// Opened at the first button press (the controller's services exist
    /// by then), kept for the rest of the run.
    operator: Option<OperatorClient>,
}

impl Web {
    pub(super) fn new(inputs: &SiteInputs) -> Web {
        let m = &inputs.map;
        let blocked: Vec<u32> = (0..m.width() * m.height())
            .filter(|&g| m.is_blocked(g))
            .collect();
        let map_json = serde_json::json!({
            "width": m.width(),
            "height": m.height(),
            "agents": inputs.link.agents,
            "drivers": inputs.link.drivers,
            "deadline_us": inputs.deadline_us,
            "blocked": blocked,
        })
        .to_string();
        Web {
            page: VIEWER_PAGE
                .replacen("__HIRAD_META__", r#"{"live": true}"#, 1)
                .replacen("__HIRAD_DATA__", "", 1),
            map_json,
            operator: None,
        }
    }

    pub(super) fn handle(
        &mut self,
        req: tiny_http::Request,
        frame: &LiveFrame,
        inputs: &SiteInputs,
    ) {
        let url = req.url().to_string();
        let (path, query) = url.split_once('?').unwrap_or((&url, ""));
        let json = |body: String, code: u16| {
            tiny_http::Response::from_string(body)
                .with_status_code(code)
                .with_header(header("Content-Type", "application/json"))
                .with_header(header("Cache-Control", "no-store"))
        };
        let resp = match (req.method(), path) {
            (tiny_http::Method::Get, "/") => tiny_http::Response::from_string(self.page.clone())
                .with_header(header("Content-Type", "text/html; charset=utf-8")),
            (tiny_http::Method::Get, "/map.json") => json(self.map_json.clone(), 200),
            (tiny_http::Method::Get, "/live.json") => json(live_json(frame, inputs), 200),
            (tiny_http::Method::Post, "/operator") => {
                let (code, body) = self.operate(query, inputs);
                json(body.to_string(), code)
            }
            _ => json(r#"{"error":"no such page"}"#.into(), 404),
        };
        let _ = req.respond(resp);
    }

    /// `op=NAME&target=ID` -> the controller's answer.
    fn operate(&mut self, query: &str, inputs: &SiteInputs) -> (u16, serde_json::Value) {
        let arg = |k: &str| {
            query
                .split('&')
                .filter_map(|kv| kv.split_once('='))
                .find(|(key, _)| *key == k)
                .map(|(_, v)| v)
        };
        let Some(&(name, op)) = OPS.iter().find(|(n, _)| Some(*n) == arg("op")) else {
            let known: Vec<&str> = OPS.iter().map(|(n, _)| *n).collect();
            return (
                400,
                serde_json::json!({"error": format!("op must be one of {}", known.join(", "))}),
            );
        };
        let target = match arg("target").map(str::parse::<u32>) {
            None if matches!(op, operator_op::PAUSE_ALL | operator_op::RESUME_ALL) => 0,
            Some(Ok(t)) => t,
            _ => {
                return (
                    400,
                    serde_json::json!({"error": format!("{name} needs target=<AGV or grid id>")}),
                );
            }
        };
        if self.operator.is_none() {
            match OperatorClient::open(&inputs.link) {
                Ok(c) => self.operator = Some(c),
                Err(e) => return (503, serde_json::json!({"error": e.to_string()})),
            }
        }
        let client = self.operator.as_ref().expect("opened above");
        match client.request(op, target, OPERATOR_TIMEOUT) {
            Ok(reply) => (
                200,
                serde_json::json!({"op": name, "target": target, "ok": true,
                    "effective_step": reply.effective_step}),
            ),
            Err(OperatorRequestError::Refused(why)) => (
                409,
                serde_json::json!({"op": name, "target": target, "ok": false, "error": why}),
            ),
            Err(e) => (
                503,
                serde_json::json!({"op": name, "target": target, "ok": false, "error": e.to_string()}),
            ),
        }
    }
}

/// The newest frame: x, y (HR-cells), m (heading | mode << 2 | fault << 5,
/// as in replays), plus the totals the page shows.
fn live_json(frame: &LiveFrame, inputs: &SiteInputs) -> String {
    let c = &inputs.counters;
    let get = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    let meta = |s: &shm_types::AgvState, held: bool| {
        viewer_meta(
            s.heading,
            s.velocity_mode,
            held || s.flags & state_flags::FAULT != 0,
        )
    };
    let states: serde_json::Map<String, serde_json::Value> = agv_states(frame)
        .iter()
        .map(|&(k, n)| (k.to_string(), n.into()))
        .collect();
    serde_json::json!({
        "step": frame.step,
        "latency_us": frame.latency_us,
        "steps": get(&c.steps),
        "deadline_misses": get(&c.deadline_misses),
        "tasks_completed": get(&c.tasks_completed),
        "drivers_up": (0..inputs.link.drivers).filter(|&d| c.driver_up(d)).count(),
        "agvs": states,
        "x": frame.states.iter().map(|s| s.x_cells).collect::<Vec<_>>(),
        "y": frame.states.iter().map(|s| s.y_cells).collect::<Vec<_>>(),
        "v": frame.states.iter().map(|s| s.velocity).collect::<Vec<_>>(),
        "m": frame.states.iter().zip(&frame.held).map(|(s, &h)| meta(s, h)).collect::<Vec<_>>(),
    })
    .to_string()
}
