//! `agv-sim view`: turns a replay file into ONE self-contained HTML page
//! (inline JS + canvas, no network) that plays the run: grid, obstacles, AGVs
//! colored by velocity mode, optional exclusion zones, timeline, play/pause,
//! speed, and the per-step latency chart (template: `viewer/viewer.html`).
//!
//! The replay is embedded as base64 of typed arrays (see the template's
//! header comment), 5 bytes per AGV per shown frame; frames are decimated
//! with a stride chosen so the page stays under a size budget.

use crate::replay::{AgvSample, Replay, ReplayError};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

const TEMPLATE: &str = hirad_runtime::site::VIEWER_PAGE;
const META_TOKEN: &str = "__HIRAD_META__";
const DATA_TOKEN: &str = "__HIRAD_DATA__";
/// Bytes of one AGV in one shown frame (x i16, y i16, meta u8).
const AGV_BYTES: u64 = 5;

/// Options of `agv-sim view`.
#[derive(Args, Debug, Clone)]
pub struct ViewArgs {
    /// Replay file written by `eval --record`.
    pub file: PathBuf,
    /// Output HTML (default: the replay path with extension .html).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Show every STRIDE-th frame (default: smallest that keeps the page
    /// under --max-mb).
    #[arg(long)]
    pub stride: Option<usize>,
    /// Size budget of the page in MB when choosing the stride.
    #[arg(long, default_value_t = 28)]
    pub max_mb: u64,
}

/// Errors of the viewer.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    /// The replay is bad.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// Writing the page failed.
    #[error("viewer {path}: {source}")]
    Io {
        /// The output file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The map's cell range does not fit the page's 16-bit coordinates.
    #[error("replay {path}: map {width} x {height} grids is too large for the viewer")]
    MapTooLarge {
        /// The replay.
        path: PathBuf,
        /// Grids.
        width: u32,
        /// Grids.
        height: u32,
    },
}

/// What [`write_viewer`] produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewerSummary {
    /// AGVs.
    pub agents: u32,
    /// Frames in the replay.
    pub frames: usize,
    /// Frames shown.
    pub shown: usize,
    /// Stride used.
    pub stride: usize,
    /// Bytes of the page.
    pub bytes: u64,
}

/// Runs `agv-sim view`.
pub fn view_main(a: &ViewArgs) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.file.with_extension("html"));
    let s = write_viewer(&a.file, &out, a.stride, a.max_mb * 1_000_000)?;
    println!(
        "wrote {} ({:.1} MB): {} AGVs, {} of {} frames (stride {})",
        out.display(),
        s.bytes as f64 / 1e6,
        s.agents,
        s.shown,
        s.frames,
        s.stride
    );
    Ok(ExitCode::SUCCESS)
}

/// Reads `replay`, writes the page to `out`; `stride` None picks the
/// smallest stride whose page fits `budget_bytes`.
pub fn write_viewer(
    replay: &Path,
    out: &Path,
    stride: Option<usize>,
    budget_bytes: u64,
) -> Result<ViewerSummary, ViewerError> {
    let (header, est_frames) = Replay::probe(replay)?;
    let stride = stride.unwrap_or_else(|| default_stride(header.agents, est_frames, budget_bytes));
    let r = Replay::read_strided(replay, stride)?;
    let max_cells = r.header.width.max(r.header.height) as u64 * 10;
    if max_cells > i16::MAX as u64 {
        return Err(ViewerError::MapTooLarge {
            path: replay.to_path_buf(),
            width: r.header.width,
            height: r.header.height,
        });
    }
    let html = render_html(&r);
    std::fs::write(out, &html).map_err(|source| ViewerError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    Ok(ViewerSummary {
        agents: r.header.agents,
        frames: r.frames.len(),
        shown: r.kept_frames(),
        stride: r.stride,
        bytes: html.len() as u64,
    })
}

/// Smallest stride whose embedded frames (base64) fit `budget_bytes`.
pub fn default_stride(agents: u32, frames: u64, budget_bytes: u64) -> usize {
    let per_frame = (agents as u64 * AGV_BYTES + 8).max(1) * 4 / 3;
    let max_shown = (budget_bytes / per_frame).max(1);
    frames.div_ceil(max_shown).max(1) as usize
}

/// The page for a replay read with [`Replay::read_strided`].
pub fn render_html(r: &Replay) -> String {
    let meta = meta_json(r).to_string();
    let data = base64(&pack(r));
    let (head, rest) = TEMPLATE.split_once(META_TOKEN).expect("template has META");
    let (mid, tail) = rest.split_once(DATA_TOKEN).expect("template has DATA");
    let mut html = String::with_capacity(TEMPLATE.len() + meta.len() + data.len());
    for part in [head, &meta, mid, &data, tail] {
        html.push_str(part);
    }
    html
}

fn meta_json(r: &Replay) -> serde_json::Value {
    let events: Vec<[u64; 3]> = r
        .events
        .iter()
        .map(|e| [e.step, e.kind as u64, e.agv as u64])
        .collect();
    serde_json::json!({
        "width": r.header.width,
        "height": r.header.height,
        "agents": r.header.agents,
        "frames": r.frames.len(),
        "kept": r.kept_frames(),
        "stride": r.stride,
        "deadline_us": r.header.deadline_us,
        "dropped_frames": r.dropped.frames,
        "events": events,
    })
}

/// The typed arrays, in the order the template unpacks them.
fn pack(r: &Replay) -> Vec<u8> {
    let kept: Vec<&[AgvSample]> = (0..r.kept_frames())
        .filter_map(|k| r.kept(k))
        .map(|(_, s)| s)
        .collect();
    let mut b = Vec::new();
    b.extend(r.frames.iter().flat_map(|f| f.latency_us.to_le_bytes()));
    b.extend(
        r.frames
            .iter()
            .flat_map(|f| (f.step.min(u32::MAX as u64) as u32).to_le_bytes()),
    );
    let all = || kept.iter().flat_map(|s| s.iter());
    b.extend(all().flat_map(|s| clamp16(s.x).to_le_bytes()));
    b.extend(all().flat_map(|s| clamp16(s.y).to_le_bytes()));
    b.extend(all().map(meta_byte));
    b.extend(r.header.blocked.iter().map(|&x| x as u8));
    b
}

fn clamp16(v: i32) -> i16 {
    v.clamp(i16::MIN as i32, i16::MAX as i32) as i16
}

/// heading | mode << 2 | fault << 5.
fn meta_byte(s: &AgvSample) -> u8 {
    let fault = s.flags & shm_types::state_flags::FAULT != 0;
    hirad_runtime::site::viewer_meta(s.heading, s.mode, fault)
}

/// Standard base64 with padding.
pub fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let n = chunk
            .iter()
            .enumerate()
            .fold(0u32, |n, (i, &b)| n | (b as u32) << (16 - 8 * i));
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(ABC[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        let cases = [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foobar", "Zm9vYmFy"),
        ];
        for (plain, enc) in cases {
            assert_eq!(base64(plain.as_bytes()), enc);
        }
    }

    #[test]
    fn default_stride_fits_budget() {
        assert_eq!(default_stride(8, 100, 28_000_000), 1);
        let s = default_stride(2000, 20_000, 28_000_000);
        let shown = 20_000u64.div_ceil(s as u64);
        assert!(
            shown * (2000 * AGV_BYTES + 8) * 4 / 3 <= 28_000_000,
            "stride {s}"
        );
        assert!(s > 1);
    }

    #[test]
    fn template_has_both_tokens_once() {
        assert_eq!(TEMPLATE.matches(META_TOKEN).count(), 1);
        assert_eq!(TEMPLATE.matches(DATA_TOKEN).count(), 1);
    }
}
