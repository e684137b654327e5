//! Macro actions (paper, "Macro-RL-Routing Layer"): the four moves and
//! stay, the output of every macro policy, in the network's output order.

use hr_model::map::Dir;

/// Macro actions in network output order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MacroAction {
    /// Row - 1.
    Up = 0,
    /// Col + 1.
    Right = 1,
    /// Row + 1.
    Down = 2,
    /// Col - 1.
    Left = 3,
    /// Stay.
    Stay = 4,
}

/// Number of macro actions.
pub const ACTIONS: usize = 5;

impl MacroAction {
    /// All actions in output order.
    pub const ALL: [MacroAction; ACTIONS] = [
        MacroAction::Up,
        MacroAction::Right,
        MacroAction::Down,
        MacroAction::Left,
        MacroAction::Stay,
    ];
    /// From an output index.
    pub fn from_index(i: usize) -> MacroAction {
        MacroAction::ALL[i.min(ACTIONS - 1)]
    }
    /// The move direction, None for stay.
    pub fn dir(self) -> Option<Dir> {
        match self {
            MacroAction::Up => Some(Dir::Up),
            MacroAction::Right => Some(Dir::Right),
            MacroAction::Down => Some(Dir::Down),
            MacroAction::Left => Some(Dir::Left),
            MacroAction::Stay => None,
        }
    }
    /// The action moving in `d`.
    pub fn from_dir(d: Dir) -> MacroAction {
        MacroAction::ALL[d as usize]
    }
}
