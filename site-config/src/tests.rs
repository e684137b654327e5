use super::*;

fn cmd() -> clap::Command {
    use clap::{Arg, ArgAction};
    clap::Command::new("demo")
        .arg(Arg::new("map").long("map"))
        .arg(Arg::new("scen").long("scen"))
        .arg(
            Arg::new("agents")
                .long("agents")
                .value_parser(clap::value_parser!(u32))
                .required(true),
        )
        .arg(
            Arg::new("clock")
                .long("clock")
                .value_parser(["lockstep", "wall"]),
        )
        .arg(Arg::new("json").long("json").action(ArgAction::SetTrue))
        .arg(Arg::new("config").long("config"))
}

fn parse(text: &str) -> Result<SiteConfig, ConfigError> {
    SiteConfig::parse(text, Path::new("/site/hirad.toml"))
}

#[test]
fn keys_become_the_options_of_the_program_that_has_them() {
    let site = parse(
        "[site]\nmap = \"warehouse-a:g1\"\nscen = \"w.scen\"\n\n[fleet]\nagents = 20\n\
         drivers = 4\n\n[telemetry]\njson = true\n",
    )
    .unwrap();
    // `drivers` is not an option of this program: left for the others.
    assert_eq!(
        site.args_for(&cmd()).unwrap(),
        [
            "--map",
            "warehouse-a:g1",
            "--scen",
            "/site/w.scen",
            "--agents",
            "20",
            "--json"
        ]
    );
}

#[test]
fn map_files_are_taken_from_the_configs_folder() {
    let site = parse("[site]\nmap = \"maps/w.map\"\n").unwrap();
    assert_eq!(
        site.args_for(&cmd()).unwrap(),
        ["--map", "/site/maps/w.map"]
    );
    let site = parse("[site]\nmap = \"/abs/w.map\"\n").unwrap();
    assert_eq!(site.args_for(&cmd()).unwrap(), ["--map", "/abs/w.map"]);
}

#[test]
fn refusals_name_file_line_and_key() {
    let cases = [
        (
            "[fleet]\nagents = 10\nagnets = 3\n",
            "/site/hirad.toml:3: unknown key `fleet.agnets` (known: fleet.agents, fleet.drivers, fleet.tasks)",
        ),
        (
            "\n[flet]\nagents = 3\n",
            "/site/hirad.toml:2: unknown key `flet` (known: sections site, fleet, run, link, controller, telemetry, web, metrics, log, vehicles)",
        ),
        ("a = 1\n", "/site/hirad.toml:1: unknown key `a`"),
        (
            "[fleet]\n\nagents = 0\n",
            "/site/hirad.toml:3: `fleet.agents` must be > 0 (got 0)",
        ),
        (
            "[fleet]\nagents = \"many\"\n",
            "/site/hirad.toml:2: `fleet.agents` must be an integer (got \"many\")",
        ),
        (
            "[run]\ndeadline_ms = -2.5\n",
            "/site/hirad.toml:2: `run.deadline_ms` must be a number > 0 (got -2.5)",
        ),
        (
            "[telemetry]\njson = 1\n",
            "/site/hirad.toml:2: `telemetry.json` must be true or false (got 1)",
        ),
        (
            "[site]\nmap = 3\n",
            "/site/hirad.toml:2: `site.map` must be a string (got 3)",
        ),
        ("[fleet]\nagents = \n", "/site/hirad.toml:2: "),
    ];
    for (text, want) in cases {
        let e = parse(text).unwrap_err().to_string();
        assert!(e.starts_with(want), "{text:?}: {e}");
    }
}

#[test]
fn values_go_through_the_programs_own_parser() {
    let site = parse("[fleet]\nagents = 20\n\n[run]\nclock = \"walll\"\n").unwrap();
    let e = site.args_for(&cmd()).unwrap_err().to_string();
    assert!(
        e.starts_with("/site/hirad.toml:5: `run.clock` invalid value 'walll' for '--clock"),
        "{e}"
    );
    let big = parse("[fleet]\nagents = 99999999999\n").unwrap();
    let e = big.args_for(&cmd()).unwrap_err().to_string();
    assert!(
        e.starts_with("/site/hirad.toml:2: `fleet.agents` invalid value"),
        "{e}"
    );
}

#[test]
fn command_line_flags_override_single_keys() {
    let dir = std::env::temp_dir().join(format!("hirad-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("hirad.toml");
    std::fs::write(&file, "[fleet]\nagents = 20\n[run]\nclock = \"wall\"\n").unwrap();
    let root = override_self(clap::Command::new("agv-sim").subcommand(cmd()));
    let argv: Vec<OsString> = ["agv-sim", "demo", "--config", file.to_str().unwrap()]
        .iter()
        .chain(&["--agents", "7"])
        .map(OsString::from)
        .collect();
    let argv = expand(&root, argv).unwrap();
    let m = root.try_get_matches_from(argv).unwrap();
    let (_, sub) = m.subcommand().unwrap();
    assert_eq!(sub.get_one::<u32>("agents"), Some(&7));
    assert_eq!(
        sub.get_one::<String>("clock").map(String::as_str),
        Some("wall")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_missing_file_is_named() {
    let root = clap::Command::new("agv-sim").subcommand(cmd());
    let argv = ["agv-sim", "demo", "--config=/nonexistent/hirad.toml"]
        .map(OsString::from)
        .to_vec();
    let e = expand(&root, argv).unwrap_err().to_string();
    assert!(e.starts_with("/nonexistent/hirad.toml: "), "{e}");
    let argv = ["agv-sim", "demo", "--config"].map(OsString::from).to_vec();
    assert_eq!(expand(&root, argv), Err(ConfigError::MissingPath));
}

#[test]
fn every_key_is_in_one_section_and_named_once() {
    for (i, k) in KEYS.iter().enumerate() {
        assert_eq!(k.name.split('.').count(), 2, "{}", k.name);
        assert!(KEYS[..i].iter().all(|o| o.name != k.name), "{}", k.name);
    }
}

#[test]
fn a_program_without_its_own_config_option_gets_the_keys_only() {
    let dir = std::env::temp_dir().join(format!("hirad-config-b-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("hirad.toml");
    std::fs::write(&file, "[fleet]\nagents = 20\n").unwrap();
    let eval = clap::Command::new("eval").arg(
        clap::Arg::new("agents")
            .long("agents")
            .value_parser(clap::value_parser!(u32)),
    );
    let root = override_self(clap::Command::new("agv-sim").subcommand(eval));
    for argv in [
        vec!["agv-sim", "eval", "--config", file.to_str().unwrap()],
        vec!["agv-sim", "eval", &format!("--config={}", file.display())],
    ] {
        let argv = expand(&root, argv.into_iter().map(OsString::from).collect()).unwrap();
        let m = root.clone().try_get_matches_from(argv).unwrap();
        assert_eq!(
            m.subcommand().unwrap().1.get_one::<u32>("agents"),
            Some(&20)
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
