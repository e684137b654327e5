//! `agv-sim plot`: figures of the paper's "Experiment" section from the
//! suite results (JSON files of [`crate::results`]): makespan vs fleet size
//! per method ("Random Map Testing"), controller step latency p99 vs fleet
//! size for Alt-DVC and Asy-DVC, and warehouse throughput vs fleet size
//! ("Warehouse Lifelong Task Testing"). PNG and SVG via `plotters`; text is
//! rendered with a TrueType font loaded at run time (`--font`, or DejaVu /
//! Liberation Sans from the usual system paths).

use crate::results::{Row, SuiteFile};
use clap::Args;
use controller::dvc::Scheduler;
use plotters::coord::Shift;
use plotters::coord::combinators::IntoLogRange;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

type BoxError = Box<dyn std::error::Error>;

/// Options of `agv-sim plot`.
#[derive(Args, Debug, Clone)]
pub struct PlotArgs {
    /// Directory with the suites' JSON result files.
    #[arg(long = "in", default_value = "results")]
    pub input: PathBuf,
    /// Directory the PNG and SVG figures are written to.
    #[arg(long, default_value = "docs")]
    pub out: PathBuf,
    /// TrueType font for the labels (default: a system sans font).
    #[arg(long)]
    pub font: Option<PathBuf>,
}

const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

fn load_font(explicit: Option<&Path>) -> Result<(), BoxError> {
    let path = match explicit {
        Some(p) => p.to_path_buf(),
        None => FONT_PATHS
            .iter()
            .map(PathBuf::from)
            .find(|p| p.is_file())
            .ok_or("no TrueType font found (tried DejaVu/Liberation Sans); pass --font FILE.ttf")?,
    };
    let bytes = std::fs::read(&path).map_err(|e| format!("font {}: {e}", path.display()))?;
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| format!("font {} is not a usable TrueType font", path.display()))?;
    Ok(())
}

/// Reads every `*.json` suite file in `dir` and its subdirectories.
pub fn read_results(dir: &Path) -> Result<Vec<SuiteFile>, BoxError> {
    let mut files = vec![];
    collect(dir, &mut files, 0)?;
    if files.is_empty() {
        return Err(format!("no suite JSON files in {}", dir.display()).into());
    }
    Ok(files)
}

fn collect(dir: &Path, files: &mut Vec<SuiteFile>, depth: u32) -> Result<(), BoxError> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut paths: Vec<PathBuf> = entries
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    paths.sort();
    for path in paths {
        if path.is_dir() && depth < 4 {
            collect(&path, files, depth + 1)?;
        } else if path.extension().is_some_and(|x| x == "json") {
            let text = std::fs::read_to_string(&path)?;
            let f: SuiteFile = serde_json::from_str(&text)
                .map_err(|e| format!("{}: not a suite result file: {e}", path.display()))?;
            files.push(f);
        }
    }
    Ok(())
}

/// A line chart: named series of (x, y) points, x on a log scale.
pub struct Chart {
    /// Title.
    pub title: String,
    /// X label.
    pub x_label: String,
    /// Y label.
    pub y_label: String,
    /// (name, points sorted by x).
    pub series: Vec<(String, Vec<(f64, f64)>)>,
}

/// Means of `value` over seeds, grouped by `name` then fleet size.
fn series_of(
    rows: &[&Row],
    name: impl Fn(&Row) -> String,
    value: impl Fn(&Row) -> f64,
) -> Vec<(String, Vec<(f64, f64)>)> {
    let mut m: BTreeMap<String, BTreeMap<usize, (f64, u32)>> = BTreeMap::new();
    for r in rows {
        let e = m.entry(name(r)).or_default().entry(r.agents).or_default();
        e.0 += value(r);
        e.1 += 1;
    }
    m.into_iter()
        .map(|(k, pts)| {
            let p = pts
                .into_iter()
                .map(|(n, (sum, c))| (n as f64, sum / c as f64))
                .collect();
            (k, p)
        })
        .collect()
}

fn bounds(chart: &Chart) -> Option<((f64, f64), f64)> {
    let pts = chart.series.iter().flat_map(|(_, p)| p.iter());
    let (mut x0, mut x1, mut y1) = (f64::MAX, f64::MIN, 0.0f64);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    (x0 <= x1).then_some(((x0 * 0.9, x1 * 1.1), (y1 * 1.1).max(1.0)))
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, chart: &Chart) -> Result<(), BoxError>
where
    DB::ErrorType: 'static,
{
    let ((x0, x1), y1) = bounds(chart).ok_or("chart without points")?;
    root.fill(&WHITE)?;
    let mut c = ChartBuilder::on(&root)
        .caption(&chart.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d((x0..x1).log_scale(), 0.0..y1)?;
    c.configure_mesh()
        .x_desc(chart.x_label.as_str())
        .y_desc(chart.y_label.as_str())
        .x_label_formatter(&|x| format!("{x:.0}"))
        .draw()?;
    for (k, (name, pts)) in chart.series.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        c.draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
        c.draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Writes `<stem>.png` and `<stem>.svg`.
pub fn render(chart: &Chart, stem: &Path) -> Result<(), BoxError> {
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    draw(
        BitMapBackend::new(&png, (900, 600)).into_drawing_area(),
        chart,
    )?;
    draw(SVGBackend::new(&svg, (900, 600)).into_drawing_area(), chart)?;
    Ok(())
}

fn world_of(r: &Row) -> Option<&str> {
    r.map.strip_prefix("random:")?.split(':').next()
}

fn method_name(r: &Row) -> String {
    if r.policy == "-" || r.policy == "greedy" {
        r.method.clone()
    } else {
        format!("{}/{}", r.method, r.policy)
    }
}

fn faults_tag(r: &Row) -> String {
    if r.faults_pct > 0.0 {
        format!(" +faults{}%", r.faults_pct)
    } else {
        String::new()
    }
}

/// The figures that the rows support.
pub fn charts(files: &[SuiteFile]) -> Vec<(String, Chart)> {
    let rows: Vec<&Row> = files.iter().flat_map(|f| f.rows.iter()).collect();
    let random: Vec<&Row> = rows
        .iter()
        .copied()
        .filter(|r| r.suite == "random")
        .collect();
    let mut worlds: Vec<&str> = random.iter().filter_map(|r| world_of(r)).collect();
    worlds.sort_by_key(|w| w.parse::<u32>().unwrap_or(0));
    worlds.dedup();
    let mut out = vec![];
    for w in worlds {
        let in_world: Vec<&Row> = random
            .iter()
            .copied()
            .filter(|r| world_of(r) == Some(w))
            .collect();
        out.push((
            format!("makespan_random_{w}"),
            Chart {
                title: format!("Makespan, random {w}x{w} worlds"),
                x_label: "AGVs".into(),
                y_label: "makespan (HR-steps)".into(),
                series: series_of(
                    &in_world,
                    |r| method_name(r) + &faults_tag(r),
                    |r| r.makespan as f64,
                ),
            },
        ));
    }
    let dvc: Vec<&Row> = random
        .iter()
        .copied()
        .filter(|r| r.method.parse::<Scheduler>().is_ok() && r.faults_pct == 0.0)
        .collect();
    if !dvc.is_empty() {
        let name = |r: &Row| format!("{}-DVC {}", r.method, world_of(r).unwrap_or("?"));
        out.push((
            "latency_p99".into(),
            Chart {
                title: "Controller step latency p99, random worlds".into(),
                x_label: "AGVs".into(),
                y_label: "p99 step latency (us)".into(),
                series: series_of(&dvc, name, |r| r.p99_us as f64),
            },
        ));
    }
    let wh: Vec<&Row> = rows
        .iter()
        .copied()
        .filter(|r| r.suite == "warehouse")
        .collect();
    if !wh.is_empty() {
        let name = |r: &Row| {
            format!(
                "{} {}{}",
                method_name(r),
                r.map.trim_start_matches("warehouse-a:"),
                faults_tag(r)
            )
        };
        out.push((
            "warehouse_throughput".into(),
            Chart {
                title: "Warehouse Layout-A throughput".into(),
                x_label: "AGVs".into(),
                y_label: "tasks per 1,000 HR-steps".into(),
                series: series_of(&wh, name, |r| r.throughput),
            },
        ));
    }
    out
}

/// Runs `agv-sim plot`.
pub fn plot_main(a: &PlotArgs) -> Result<ExitCode, BoxError> {
    let files = read_results(&a.input)?;
    load_font(a.font.as_deref())?;
    std::fs::create_dir_all(&a.out)?;
    let charts = charts(&files);
    if charts.is_empty() {
        return Err("the results hold no random or warehouse rows to plot".into());
    }
    for (stem, chart) in &charts {
        let path = a.out.join(stem);
        render(chart, &path)?;
        println!("wrote {}.png and {}.svg", path.display(), path.display());
    }
    let tables = a.out.join("results.md");
    std::fs::write(&tables, tables_markdown(&files))?;
    println!("wrote {}", tables.display());
    Ok(ExitCode::SUCCESS)
}

/// All suites' Markdown tables under one heading each.
pub fn tables_markdown(files: &[SuiteFile]) -> String {
    let mut s = String::from(
        "# Experiment results\n\nGenerated by `agv-sim plot` from the suite JSON files.\n",
    );
    for f in files {
        let faults = if f.faults_pct > 0.0 {
            format!(", faults {}%", f.faults_pct)
        } else {
            String::new()
        };
        s.push_str(&format!("\n## Suite `{}`{faults}\n\n", f.suite));
        s.push_str(&crate::results::markdown(f));
    }
    s
}
