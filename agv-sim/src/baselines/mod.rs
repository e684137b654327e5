//! Baselines of the paper's comparisons ("Random Map Testing", "Warehouse
//! Lifelong Task Testing"), run in the same simulator as HiRAD: PIBT as the
//! classical one-step planner, executed under the HR kinematic model.
//! (HiRAD-Asy, HiRAD-Alt and the stop-and-go variant are configurations of
//! [`controller::dvc::Controller`].)

pub mod executor;
pub mod pibt;

pub use executor::PibtFleet;
pub use pibt::Pibt;
