//! The terminal conditions of one LM (ALGORITHM.md 4.4, 4.5, 5.4): the single-LM
//! checks, the multi-LM individual state that can fall back, the symmetry counter and
//! the detection an episode ends with.

use super::*;

impl LearningModule {
    /// The terminal checks of 4.4 and the symmetry check of 4.5, run after a processed
    /// step (for several LMs: after votes). Returns the terminal state once set.
    pub fn check_terminal(&mut self) -> Option<TerminalState> {
        if self.detection.is_some() {
            return self.detection.as_ref().map(|d| d.terminal_state);
        }
        let terminal = self.config.terminal.clone();
        if self.lm_steps > terminal.min_eval_steps {
            if self.no_match {
                self.finish(TerminalState::NoMatch, None);
            } else if let Some(symmetric) = self.check_match() {
                self.finish(TerminalState::Match, Some(symmetric));
            }
        }
        if self.detection.is_none() && self.lm_steps >= terminal.max_eval_steps {
            self.finish(TerminalState::TimeOut, None);
        }
        self.detection.as_ref().map(|d| d.terminal_state)
    }

    /// ALGORITHM.md 5.4 / Monty's `update_terminal_condition` for one LM of several,
    /// after votes, on every processed step once the episode's matching steps exceed
    /// `min_eval_steps`, whether or not this LM processed the step. Unlike
    /// [`Self::check_terminal`] nothing is final: a `match` falls back to none when the
    /// object or pose is no longer unique, and the LM keeps updating and voting until
    /// [`Self::finish_individual`] ends its episode. Returns the current state.
    pub fn update_individual_terminal(&mut self) -> Option<TerminalState> {
        if self.detection.is_some() {
            return self.detection.as_ref().map(|d| d.terminal_state);
        }
        let was_match = matches!(self.individual, Some((TerminalState::Match, _)));
        if self.possible_matches.is_empty() {
            self.individual = Some((TerminalState::NoMatch, Vec::new()));
        } else if self.lm_steps > 0 && self.possible_matches.len() == 1 {
            match self.check_match() {
                Some(symmetric) => self.individual = Some((TerminalState::Match, symmetric)),
                None if was_match => self.individual = None,
                None => {}
            }
        } else {
            self.clear_possible_flags();
            if was_match {
                self.individual = None;
            }
        }
        // Votes that restored a possible match clear `no_match` (5.3).
        if matches!(self.individual, Some((TerminalState::NoMatch, _))) && !self.no_match {
            self.individual = None;
        }
        self.individual.as_ref().map(|(t, _)| *t)
    }

    /// Ends a multi-LM episode for this LM: with its current `match` (and symmetric
    /// set) or `no_match` if it has one, else as a time-out on the MLH.
    pub fn finish_individual(&mut self) -> &Detection {
        if self.detection.is_none() {
            match self.individual.take() {
                Some((TerminalState::Match, symmetric)) => {
                    self.finish(TerminalState::Match, Some(symmetric))
                }
                Some((TerminalState::NoMatch, _)) => self.finish(TerminalState::NoMatch, None),
                _ => self.finish(TerminalState::TimeOut, None),
            }
        }
        self.detection.as_ref().expect("finish sets the detection")
    }

    /// Ends the episode as a time-out now (e.g. the env-step limit or an exhausted
    /// stream), reporting the MLH object if its evidence is high enough.
    pub fn time_out(&mut self) -> &Detection {
        if self.detection.is_none() {
            self.finish(TerminalState::TimeOut, None);
        }
        self.detection.as_ref().expect("finish sets the detection")
    }

    /// `Some(symmetric pose set)` when the LM matches: one possible object whose pose is
    /// resolved (empty set) or symmetric (the possible poses, 4.5).
    pub(super) fn check_match(&mut self) -> Option<Vec<usize>> {
        if self.possible_matches.len() != 1 {
            self.clear_possible_flags();
            return None;
        }
        let m = self.possible_matches[0];
        let (_, g_m) = self.best[m]?;
        if g_m <= self.config.object_evidence_threshold {
            self.clear_possible_flags();
            return None;
        }
        let threshold = g_m - g_m * self.config.x_percent_threshold / 100.0;
        let h = &self.hypotheses[m];
        let now: Vec<usize> = (0..h.len())
            .filter(|&k| h.evidence()[k] > threshold)
            .collect();
        // Counted: the threshold (2), and per possible pose the mean's sum (3) and
        // distance (3 + 7) and the rotation angle to the MLH (a trace of a product, 17;
        // its cosine, 2; arccos), then the mean's division (3).
        self.add_lm_flops(2 + 3 + now.len() as u64 * (3 + 10 + 17 + 2 + 26));
        let resolved = self.pose_resolved(m, &now);
        let symmetric = self.update_symmetry(m, &now);
        if symmetric {
            Some(now)
        } else if resolved {
            Some(Vec::new())
        } else {
            None
        }
    }

    /// ALGORITHM.md 4.4 "Pose resolved": locations within `path_similarity_threshold` of
    /// their mean (strict) and rotations within `pose_similarity_threshold` of the MLH.
    pub(super) fn pose_resolved(&self, m: usize, now: &[usize]) -> bool {
        let Some(mlh) = self.mlh.as_ref().filter(|mlh| mlh.object_index == m) else {
            return false;
        };
        if now.is_empty() {
            return false;
        }
        let h = &self.hypotheses[m];
        let mean = now
            .iter()
            .fold(Vec3::zeros(), |acc, &k| acc + Vec3::from(h.locations()[k]))
            / now.len() as f64;
        let near = now.iter().all(|&k| {
            (Vec3::from(h.locations()[k]) - mean).norm() < self.config.path_similarity_threshold
        });
        // Monty compares the MLH rotation, made orthonormal by SciPy, with the possible
        // poses' stored matrices as they are.
        let mlh_rotation = row_major(mlh.body_from_model.inverse().matrix());
        near && now.iter().all(|&k| {
            rotation_angle_between(&mlh_rotation, &h.rotations()[k])
                <= self.config.pose_similarity_threshold
        })
    }

    /// ALGORITHM.md 4.5 (`_check_for_symmetry`): compares this check's possible poses
    /// with the flagged ones of the previous check and updates the counter, but only
    /// when this LM processed the step (an LM of several is checked on steps when only
    /// others did); then flags this check's poses. Without a previous set (the first
    /// check, or flags cleared since) there is no symmetry this time, whatever the
    /// counter says.
    pub(super) fn update_symmetry(&mut self, m: usize, now: &[usize]) -> bool {
        let h = &mut self.hypotheses[m];
        let previous = h.possible().iter().filter(|p| **p).count();
        let symmetric = if previous == 0 {
            false
        } else {
            if self.last_processed {
                let overlap = now.iter().filter(|&&k| h.possible()[k]).count();
                if overlap as f64 / now.len() as f64 > 0.9 {
                    self.symmetry_evidence += 1;
                } else {
                    self.symmetry_evidence = 0;
                }
            }
            self.symmetry_evidence >= self.config.required_symmetry_evidence
        };
        let flags = h.possible_mut();
        flags.fill(false);
        for &k in now {
            flags[k] = true;
        }
        symmetric
    }

    pub(super) fn clear_possible_flags(&mut self) {
        for h in &mut self.hypotheses {
            h.possible_mut().fill(false);
        }
    }

    pub(super) fn finish(&mut self, terminal_state: TerminalState, symmetric: Option<Vec<usize>>) {
        let detected = match terminal_state {
            TerminalState::Match => self.mlh.as_ref(),
            TerminalState::TimeOut => self
                .mlh
                .as_ref()
                .filter(|m| m.evidence > self.config.object_evidence_threshold),
            TerminalState::NoMatch => None,
        };
        let (symmetric_rotations, symmetric_locations) = match (&symmetric, detected) {
            (Some(ids), Some(mlh)) if !ids.is_empty() => {
                let h = &self.hypotheses[mlh.object_index];
                (
                    ids.iter()
                        .map(|&k| body_from_model(&h.rotations()[k]))
                        .collect(),
                    ids.iter().map(|&k| Vec3::from(h.locations()[k])).collect(),
                )
            }
            _ => (Vec::new(), Vec::new()),
        };
        self.detection = Some(Detection {
            terminal_state,
            object: detected.map(|m| m.object.clone()),
            body_from_model: detected.map(|m| m.body_from_model),
            location: detected.map(|m| m.location),
            symmetric_rotations,
            symmetric_locations,
            lm_steps: self.lm_steps,
            saw_object: self.saw_object,
            mlh_object: self.mlh.as_ref().map(|m| m.object.clone()),
            mlh_body_from_model: self.mlh.as_ref().map(|m| m.body_from_model),
        });
    }
}
