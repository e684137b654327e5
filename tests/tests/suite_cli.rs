//! The experiment harness end to end: `agv-sim eval --suite` writes CSV,
//! JSON and Markdown with every row collision-free, and `agv-sim plot`
//! turns them into PNG + SVG figures and a results page.

use hirad_tests::{bin, output_text};
use std::path::Path;
use std::process::Command;

fn run(args: &[&str]) -> String {
    let (ok, text) = output_text(Command::new(bin("agv-sim")).args(args));
    assert!(ok, "agv-sim {args:?} failed:\n{text}");
    text
}

#[test]
fn suite_writes_results_and_plot_draws_them() {
    let dir = std::env::temp_dir().join(format!("hirad-suite-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let results = dir.join("results");
    let random = results.join("random");
    let r = random.to_str().unwrap();
    let suite = |cells: &[&str]| {
        let mut args = vec!["eval", "--suite", "random", "--worlds", "40", "--out", r];
        args.extend_from_slice(cells);
        run(&args)
    };
    suite(&[
        "--fleets",
        "16,32",
        "--maps",
        "2",
        "--methods",
        "asy,alt,pibt",
        "--policies",
        "greedy",
    ]);
    suite(&[
        "--fleets",
        "16",
        "--maps",
        "1",
        "--methods",
        "asy",
        "--faults",
        "25%",
    ]);
    for f in [
        "random.csv",
        "random.json",
        "random.md",
        "random-faults25.json",
    ] {
        assert!(random.join(f).is_file(), "{f} written");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(random.join("random.json")).unwrap())
            .unwrap();
    let rows = json["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 2 * 2 * 3, "fleets x maps x methods");
    for row in rows {
        assert_eq!(row["collisions"].as_u64(), Some(0), "{row}");
        assert_eq!(row["kinematic"].as_u64(), Some(0), "{row}");
        // The field movingai-vs-pibt reads; MS counts arrived AGVs only.
        let lb = row["makespan_lb_steps"].as_u64().expect("MS bound");
        if row["finished"] == true {
            assert!(row["makespan"].as_u64() >= Some(lb), "{row}");
        }
    }
    let faulty: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(random.join("random-faults25.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(faulty["faults_pct"].as_f64(), Some(25.0), "{faulty}");
    assert!(
        faulty["rows"][0]["fault_spells"].as_u64().is_some(),
        "{faulty}"
    );
    let md = std::fs::read_to_string(random.join("random.md")).unwrap();
    assert!(md.contains("| random:40:0.1 | 16 | asy |"), "{md}");
    assert!(md.contains("| MS | MS/LB | FP | FT | FT/LB |"), "{md}");
    let csv = std::fs::read_to_string(random.join("random.csv")).unwrap();
    assert!(
        csv.lines().next().unwrap().contains("makespan_lb_steps"),
        "{csv}"
    );

    let docs = dir.join("docs");
    let fonts = [
        "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    ];
    if !fonts.iter().any(|f| Path::new(f).exists()) {
        eprintln!("skipping the plot half: no TrueType font on this machine");
        return;
    }
    run(&[
        "plot",
        "--in",
        results.to_str().unwrap(),
        "--out",
        docs.to_str().unwrap(),
    ]);
    for f in [
        "makespan_random_40.png",
        "makespan_random_40.svg",
        "latency_p99.png",
        "results.md",
    ] {
        let p = docs.join(f);
        assert!(
            p.is_file() && p.metadata().unwrap().len() > 200,
            "{f} drawn"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A 401 x 401 serpentine: one aisle of about 80,000 grids, longer than a
/// distance field holds. Two AGVs at its ends are refused with a message
/// naming the map, the grids and the limit; nothing panics.
#[test]
fn a_serpentine_longer_than_a_distance_field_is_refused_clearly() {
    let side = 401;
    let dir = std::env::temp_dir().join(format!("hirad-snake-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut map = format!("type octile\nheight {side}\nwidth {side}\nmap\n");
    for r in 0..side {
        let gap = if (r / 2) % 2 == 0 { side - 1 } else { 0 };
        let row: String = (0..side)
            .map(|c| if r % 2 == 1 && c != gap { '@' } else { '.' })
            .collect();
        map.push_str(&row);
        map.push('\n');
    }
    let (m, s) = (dir.join("snake.map"), dir.join("snake.scen"));
    std::fs::write(&m, map).unwrap();
    let last = side - 1;
    std::fs::write(
        &s,
        format!(
            "version 1\n0\tsnake.map\t{side}\t{side}\t0\t0\t0\t{last}\t1\n\
             0\tsnake.map\t{side}\t{side}\t0\t{last}\t0\t0\t1\n"
        ),
    )
    .unwrap();
    let (ok, text) = output_text(Command::new(bin("agv-sim")).args([
        "eval",
        "--map",
        m.to_str().unwrap(),
        "--scen",
        s.to_str().unwrap(),
        "--agents",
        "2",
    ]));
    assert!(!ok, "refused:\n{text}");
    assert!(!text.contains("panicked"), "{text}");
    assert!(
        text.contains("map snake") && text.contains("65534") && text.contains("apart"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
