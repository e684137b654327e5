use agv_sim::runner::Episode;
use agv_sim::scenario;
use controller::dvc::Controller;
use controller::map::spec::MapSpec;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let spec: MapSpec = args[1].parse().unwrap();
    let n: usize = args[2].parse().unwrap();
    let seed: u64 = args[3].parse().unwrap();
    let steps: u64 = args[4].parse().unwrap();
    let mut sc = scenario::build(&spec, None, n, seed, 1000).unwrap();
    let ctl = Controller::builder(sc.map.clone(), n).build().unwrap();
    let map = sc.map.clone();
    let mut ep = Episode::new(ctl, &sc.starts, sc.workload.source(), true).unwrap();
    let mut watch: Vec<usize> = args[5..].iter().map(|a| a.parse().unwrap()).collect();
    if let Ok(cell) = std::env::var("AT") {
        let (y, x): (i32, i32) = {
            let v: Vec<i32> = cell.split(',').map(|p| p.parse().unwrap()).collect();
            (v[0], v[1])
        };
        for _ in 0..steps - 41 {
            ep.step().unwrap();
        }
        let i = ep
            .states()
            .iter()
            .position(|s| (s.y_cells - y).abs() + (s.x_cells - x).abs() <= 10)
            .unwrap();
        println!("agent at {cell}: {i}");
        watch.push(i);
        for t in steps - 41..steps {
            ep.step().unwrap();
            for &i in &watch {
                let s = ep.states()[i];
                let d = ep.controller().demand(i as u32);
                println!(
                    "t{t} agv{i} ({},{}) h{} v{} m{} w{} demand {}@{}",
                    s.y_cells,
                    s.x_cells,
                    s.heading,
                    s.velocity,
                    s.velocity_mode,
                    ep.controller().waited(i as u32),
                    d.wait,
                    d.from()
                );
            }
        }
        return;
    }
    for t in 0..steps {
        ep.step().unwrap();
        if t + 40 >= steps {
            for &i in &watch {
                let s = ep.states()[i];
                let d = ep.controller().demand(i as u32);
                println!(
                    "t{t} agv{i} ({},{}) h{} v{} m{} w{} demand {}@{}",
                    s.y_cells,
                    s.x_cells,
                    s.heading,
                    s.velocity,
                    s.velocity_mode,
                    ep.controller().waited(i as u32),
                    d.wait,
                    d.from()
                );
            }
        }
    }
    let (w, h) = (map.width() as i32, map.height() as i32);
    let mut grid = vec![vec!['.'; w as usize]; h as usize];
    for g in 0..map.len() as u32 {
        if map.is_blocked(g) {
            let (r, c) = map.row_col(g);
            grid[r as usize][c as usize] = '#';
        }
    }
    for (i, s) in ep.states().iter().enumerate() {
        let (r, c) = (s.y_cells / 10, s.x_cells / 10);
        let goal = ep.controller().goal(i as u32);
        let at = goal.map(|g| map.row_col(g));
        let stuck = at != Some((r, c));
        grid[r as usize][c as usize] = if stuck {
            (b'a' + (i % 26) as u8) as char
        } else {
            'o'
        };
        if stuck {
            println!(
                "agv {i} at ({r},{c}) v={} goal {:?} waited {}",
                s.velocity,
                at,
                ep.controller().waited(i as u32)
            );
            if let Some((gr, gc)) = at {
                if grid[gr as usize][gc as usize] == '.' {
                    grid[gr as usize][gc as usize] = (b'A' + (i % 26) as u8) as char;
                }
            }
        }
    }
    for row in grid {
        println!("{}", row.into_iter().collect::<String>());
    }
}
