//! Distant-agent policies: the informed random walk (ALGORITHM.md 7.4a) and the spiral
//! scan used for learning (7.5).

use cmp_messages::Action;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::MotorConfig;

fn look_up(agent_id: &str, degrees: f64, constraint: f64) -> Action {
    Action::LookUp {
        agent_id: agent_id.into(),
        rotation_degrees: degrees,
        constraint_degrees: constraint,
    }
}

fn look_down(agent_id: &str, degrees: f64, constraint: f64) -> Action {
    Action::LookDown {
        agent_id: agent_id.into(),
        rotation_degrees: degrees,
        constraint_degrees: constraint,
    }
}

fn turn_left(agent_id: &str, degrees: f64) -> Action {
    Action::TurnLeft {
        agent_id: agent_id.into(),
        rotation_degrees: degrees,
    }
}

fn turn_right(agent_id: &str, degrees: f64) -> Action {
    Action::TurnRight {
        agent_id: agent_id.into(),
        rotation_degrees: degrees,
    }
}

/// The action that undoes `action` (same type, negated amount).
fn negated(action: &Action) -> Action {
    match action.clone() {
        Action::LookUp {
            agent_id,
            rotation_degrees,
            constraint_degrees,
        } => Action::LookUp {
            agent_id,
            rotation_degrees: -rotation_degrees,
            constraint_degrees,
        },
        Action::LookDown {
            agent_id,
            rotation_degrees,
            constraint_degrees,
        } => Action::LookDown {
            agent_id,
            rotation_degrees: -rotation_degrees,
            constraint_degrees,
        },
        Action::TurnLeft {
            agent_id,
            rotation_degrees,
        } => Action::TurnLeft {
            agent_id,
            rotation_degrees: -rotation_degrees,
        },
        Action::TurnRight {
            agent_id,
            rotation_degrees,
        } => Action::TurnRight {
            agent_id,
            rotation_degrees: -rotation_degrees,
        },
        other => other,
    }
}

/// The informed random walk (ALGORITHM.md 7.4a): while the patch centre is on the
/// object, a uniformly chosen 5-degree look or turn; after a step off the object, the
/// opposite of the last action, so the view returns to where it was.
#[derive(Debug, Clone)]
pub struct RandomWalk {
    agent_id: String,
    rotation_degrees: f64,
    constraint_degrees: f64,
    undo: Option<Action>,
}

impl RandomWalk {
    /// A walk for `agent_id` with the config's step and pitch bound.
    pub fn new(agent_id: &str, config: &MotorConfig) -> Self {
        Self {
            agent_id: agent_id.into(),
            rotation_degrees: config.rotation_degrees,
            constraint_degrees: config.constraint_degrees,
            undo: None,
        }
    }

    /// Forgets the last action (after a jump or at an episode start).
    pub fn reset(&mut self) {
        self.undo = None;
    }

    /// The next actions given whether the patch centre is on the object.
    pub fn next(&mut self, on_object: bool, rng: &mut ChaCha8Rng) -> Vec<Action> {
        let (id, step, bound) = (
            self.agent_id.as_str(),
            self.rotation_degrees,
            self.constraint_degrees,
        );
        if on_object {
            let action = match rng.gen_range(0..4) {
                0 => look_up(id, step, bound),
                1 => look_down(id, step, bound),
                2 => turn_left(id, step),
                _ => turn_right(id, step),
            };
            self.undo = Some(negated(&action));
            vec![action]
        } else if let Some(undo) = self.undo.take() {
            self.undo = Some(negated(&undo));
            vec![undo]
        } else {
            Vec::new()
        }
    }
}

/// The spiral scan of ALGORITHM.md 7.5: legs of Up 1, Left 1, Down 2, Right 2, Up 3, ...
/// 5-degree steps, stopping once a leg would span 90 degrees (307 actions).
#[derive(Debug, Clone)]
pub struct SpiralScan {
    agent_id: String,
    step_degrees: f64,
    constraint_degrees: f64,
    steps_per_leg: usize,
    action_index: usize,
    steps_on_leg: usize,
}

impl SpiralScan {
    /// A scan for `agent_id` with the config's step.
    pub fn new(agent_id: &str, config: &MotorConfig) -> Self {
        Self {
            agent_id: agent_id.into(),
            step_degrees: config.rotation_degrees,
            constraint_degrees: config.constraint_degrees,
            steps_per_leg: 1,
            action_index: 0,
            steps_on_leg: 0,
        }
    }

    /// The next action, or `None` when the scan is finished.
    pub fn next_action(&mut self) -> Option<Action> {
        if self.steps_per_leg as f64 * self.step_degrees >= 90.0 {
            return None;
        }
        if self.steps_on_leg == self.steps_per_leg {
            self.action_index += 1;
            self.steps_on_leg = 0;
            if self.action_index == 2 {
                self.steps_per_leg += 1;
            }
            if self.action_index == 4 {
                self.action_index = 0;
                self.steps_per_leg += 1;
            }
        }
        self.steps_on_leg += 1;
        let (id, step, bound) = (
            self.agent_id.as_str(),
            self.step_degrees,
            self.constraint_degrees,
        );
        Some(match self.action_index {
            0 => look_up(id, step, bound),
            1 => turn_left(id, step),
            2 => look_down(id, step, bound),
            _ => turn_right(id, step),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn spiral_has_307_actions_in_growing_legs() {
        let mut scan = SpiralScan::new("agent_0", &MotorConfig::default());
        let mut actions = Vec::new();
        while let Some(a) = scan.next_action() {
            actions.push(a);
        }
        assert_eq!(actions.len(), 307);
        // Legs: Up 1, Left 1, Down 2, Right 2, Up 3 ...
        let kinds: Vec<&str> = actions
            .iter()
            .map(|a| match a {
                Action::LookUp { .. } => "U",
                Action::TurnLeft { .. } => "L",
                Action::LookDown { .. } => "D",
                _ => "R",
            })
            .collect();
        assert_eq!(kinds[..9].concat(), "ULDDRRUUU");
        assert_eq!(*kinds.last().unwrap(), "D");
    }

    #[test]
    fn random_walk_undoes_an_off_object_step_and_is_seeded() {
        let config = MotorConfig::default();
        let mut walk = RandomWalk::new("agent_0", &config);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let first = walk.next(true, &mut rng);
        let undo = walk.next(false, &mut rng);
        assert_eq!(undo, vec![negated(&first[0])]);
        // Two further off-object steps alternate, never drifting further away.
        let redo = walk.next(false, &mut rng);
        assert_eq!(redo, first);
        let mut a = RandomWalk::new("agent_0", &config);
        let mut b = RandomWalk::new("agent_0", &config);
        let (mut ra, mut rb) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
        for _ in 0..50 {
            assert_eq!(a.next(true, &mut ra), b.next(true, &mut rb));
        }
        let mut fresh = RandomWalk::new("agent_0", &config);
        assert!(fresh.next(false, &mut rng).is_empty());
    }
}
