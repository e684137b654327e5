//! Training checkpoints (appendix "Macro-RL-Routing Training"; resumable
//! runs): the network and Adam state as burnpack files plus a small
//! `key=value` progress file, all in the output directory.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;

use super::TrainError;
use controller::policy::learned::model::{PolicyConfig, PolicyNet};

/// Progress of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Progress {
    /// Curriculum stage index.
    pub stage: usize,
    /// Updates done in that stage.
    pub stage_updates: u64,
    /// Updates done in total.
    pub updates: u64,
    /// Training seconds spent in total (over all runs).
    pub seconds: f64,
    /// Best SR1 score seen on the final stage (see `super::score`).
    pub best: f64,
}

/// The files of a run, all inside its output directory.
pub struct Paths {
    /// The output directory.
    pub dir: PathBuf,
    /// Latest network.
    pub model: PathBuf,
    /// Latest optimiser state.
    pub optim: PathBuf,
    /// Progress file.
    pub progress: PathBuf,
    /// Best-scoring network.
    pub best: PathBuf,
    /// Scores of the best network.
    pub best_report: PathBuf,
    /// Training log.
    pub log: PathBuf,
}

impl Paths {
    /// Paths below `dir`.
    pub fn new(dir: &Path) -> Paths {
        Paths {
            dir: dir.to_path_buf(),
            model: dir.join("model.bpk"),
            optim: dir.join("optim.bpk"),
            progress: dir.join("progress.txt"),
            best: dir.join("best.bpk"),
            best_report: dir.join("best.txt"),
            log: dir.join("train.log"),
        }
    }
}

fn io(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Io(format!("{}: {e}", path.display()))
}

/// Writes the network, the optimiser and the progress.
pub fn save(
    paths: &Paths,
    model: &PolicyNet,
    optim: &ModuleOptimizer,
    p: &Progress,
) -> Result<(), TrainError> {
    fs::create_dir_all(&paths.dir).map_err(|e| io(&paths.dir, e))?;
    save_net(model, &paths.model)?;
    optim.save(&paths.optim).map_err(|e| io(&paths.optim, e))?;
    let text = format!(
        "stage={}\nstage_updates={}\nupdates={}\nseconds={}\nbest={}\n",
        p.stage, p.stage_updates, p.updates, p.seconds, p.best
    );
    fs::write(&paths.progress, text).map_err(|e| io(&paths.progress, e))
}

/// Writes the inference copy of `model` to `path` (burnpack).
pub fn save_net(model: &PolicyNet, path: &Path) -> Result<(), TrainError> {
    model.valid().save_file(path).map_err(|e| io(path, e))
}

/// Reads a network written by [`save_net`] (or the shipped one) onto `dev`.
pub fn load_net(path: &Path, dev: &Device) -> Result<PolicyNet, TrainError> {
    PolicyConfig::new()
        .init(dev)
        .try_load_file(path)
        .map_err(|e| io(path, e))
}

/// Reads a checkpoint: network on `dev`, optimiser, progress.
pub fn load(
    paths: &Paths,
    dev: &Device,
    optim: ModuleOptimizer,
) -> Result<(PolicyNet, ModuleOptimizer, Progress), TrainError> {
    let model = load_net(&paths.model, dev)?;
    let optim = optim.load(&paths.optim).map_err(|e| io(&paths.optim, e))?;
    let text = fs::read_to_string(&paths.progress).map_err(|e| io(&paths.progress, e))?;
    Ok((model, optim, parse_progress(&text)?))
}

fn parse_progress(text: &str) -> Result<Progress, TrainError> {
    let mut p = Progress::default();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let (k, v) = line
            .split_once('=')
            .ok_or_else(|| TrainError::Io(format!("progress file: bad line {line:?}")))?;
        let bad = || TrainError::Io(format!("progress file: bad value in {line:?}"));
        match k {
            "stage" => p.stage = v.parse().map_err(|_| bad())?,
            "stage_updates" => p.stage_updates = v.parse().map_err(|_| bad())?,
            "updates" => p.updates = v.parse().map_err(|_| bad())?,
            "seconds" => p.seconds = v.parse().map_err(|_| bad())?,
            "best" => p.best = v.parse().map_err(|_| bad())?,
            _ => {}
        }
    }
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_round_trips() {
        let p = Progress {
            stage: 3,
            stage_updates: 7,
            updates: 99,
            seconds: 12.5,
            best: 0.75,
        };
        let text = format!(
            "stage={}\nstage_updates={}\nupdates={}\nseconds={}\nbest={}\n",
            p.stage, p.stage_updates, p.updates, p.seconds, p.best
        );
        assert_eq!(parse_progress(&text).unwrap(), p);
        assert!(parse_progress("stage=x\n").is_err());
    }

    #[test]
    fn a_network_file_loads_or_the_error_names_it() {
        let dev = Device::flex();
        let shipped =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../controller/weights/policy.bpk");
        assert!(load_net(&shipped, &dev).is_ok(), "the shipped network");
        let dir = std::env::temp_dir().join(format!("hirad-load-net-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let garbage = dir.join("garbage.bpk");
        fs::write(&garbage, b"not a burnpack").unwrap();
        for path in [dir.join("missing.bpk"), garbage] {
            let Err(e) = load_net(&path, &dev) else {
                panic!("{} loaded", path.display());
            };
            assert!(e.to_string().contains(&path.display().to_string()), "{e}");
        }
        fs::remove_dir_all(&dir).unwrap();
    }
}
