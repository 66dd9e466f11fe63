//! Issue 19, items 2 and 4: in a multi-LM episode the symmetry counter of an LM moves
//! only on steps it processed (ALGORITHM.md 4.5, Monty's `_check_for_symmetry`), and an
//! LM leaves `no_match` as soon as something is possible again, with or without votes
//! (5.3, Monty's `update_stats_after_vote`).

mod support;

use std::sync::Arc;

use cmp_messages::geometry::sample_uniform_rotation;
use cmp_messages::State;
use learning_module::voting::{VotingConfig, VotingLms};
use learning_module::{EvidenceThreshold, LearningModule, LmConfig, ModelStore, TerminalState};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use support::*;

fn memory(rng: &mut ChaCha8Rng) -> Arc<ModelStore> {
    three_object_memory(rng)
}

/// An LM that can match only by symmetry (a zero location spread is never "resolved",
/// 4.4) after `min_eval_steps` = 5, with the given counter target.
fn symmetry_only(required_symmetry_evidence: usize) -> LmConfig {
    let mut c = LmConfig::default();
    c.terminal.min_eval_steps = 5;
    c.path_similarity_threshold = 0.0;
    c.required_symmetry_evidence = required_symmetry_evidence;
    c
}

/// The same location, nothing for the evidence update (an off-object or filtered patch).
fn location_only(mut state: State) -> State {
    state.process_features_in_lm = false;
    state
}

/// Two LMs on one walk over the mug: LM 0 processes every step and can never match;
/// LM 1 processes until it is checked with one possible match and flagged poses, then
/// gets location-only States. Returns the episode and LM 1's counter at the switch.
struct Run {
    lms: VotingLms,
    switched_at: usize,
    counter_at_switch: usize,
}

fn run(lm1_required: usize, min_lms_match: usize, steps: usize, seed: u64) -> Run {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let store = memory(&mut rng);
    let lms = vec![
        LearningModule::new(symmetry_only(usize::MAX), store.clone()).unwrap(),
        LearningModule::new(symmetry_only(lm1_required), store.clone()).unwrap(),
    ];
    let voting = VotingConfig {
        min_lms_match,
        ..VotingConfig::default()
    };
    let mut lms = VotingLms::new(lms, voting).unwrap();
    let object = mug();
    let cloud = object.sample(20_000, &mut rng);
    let body_from_model = sample_uniform_rotation(&mut rng);
    let path = surface_walk(&cloud, steps, &mut rng);
    let mut switched: Option<(usize, usize)> = None;
    for (t, p) in path.iter().enumerate() {
        let state = state_of(p, &body_from_model, &object_position());
        let second = if switched.is_some() {
            location_only(state.clone())
        } else {
            state.clone()
        };
        let done = lms.step(&[state, second]).unwrap().done;
        assert!(
            !done || switched.is_some(),
            "the episode ended at step {t} before LM 1 was switched"
        );
        if done {
            break;
        }
        let lm1 = &lms.lms()[1];
        let flagged = lm1
            .possible_matches()
            .first()
            .is_some_and(|&m| lm1.hypotheses(m).possible().iter().any(|p| *p));
        if switched.is_none() && lm1.possible_matches().len() == 1 && flagged {
            switched = Some((t, lm1.symmetry_evidence()));
        }
    }
    let (switched_at, counter_at_switch) = switched.expect("LM 1 reached one possible match");
    Run {
        lms,
        switched_at,
        counter_at_switch,
    }
}

/// Location-only steps of an LM after `min_eval_steps` leave its counter where it was,
/// while the other LM's processed steps keep the episode's checks running.
#[test]
fn location_only_steps_never_increment_the_symmetry_counter() {
    let r = run(usize::MAX, 2, 60, 19);
    let lm1 = &r.lms.lms()[1];
    eprintln!(
        "switched at step {} with counter {}; after 60 steps: counter {}, {} processed steps",
        r.switched_at,
        r.counter_at_switch,
        lm1.symmetry_evidence(),
        lm1.lm_steps()
    );
    assert!(r.switched_at + 30 < 60, "too few location-only steps");
    assert_eq!(lm1.lm_steps(), r.switched_at + 1);
    assert_eq!(lm1.symmetry_evidence(), r.counter_at_switch);
}

/// With one match enough to end the episode, an LM whose patch stops processing
/// features cannot end it by symmetry: its counter never reaches 5.
#[test]
fn an_lm_that_stops_processing_cannot_end_the_episode_by_symmetry() {
    let r = run(5, 1, 60, 19);
    assert!(r.counter_at_switch < 5);
    assert!(
        !r.lms.is_done(),
        "the episode ended with LM 1 in {:?}",
        r.lms.lms()[1].detection().map(|d| d.terminal_state)
    );
    for lm in r.lms.lms() {
        assert_ne!(
            lm.detection().map(|d| d.terminal_state),
            Some(TerminalState::Match)
        );
    }
}

/// An LM whose patch is carried 1 m away for a while loses evidence everywhere until
/// nothing is possible (`no_match`, checked after `min_eval_steps`); back on the object it
/// regains evidence and leaves `no_match` although it receives no votes.
#[test]
fn no_match_clears_when_something_is_possible_again_without_votes() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let store = memory(&mut rng);
    let mut config = symmetry_only(usize::MAX);
    config.evidence_threshold_config = EvidenceThreshold::All;
    let lms = (0..2)
        .map(|_| LearningModule::new(config.clone(), store.clone()).unwrap())
        .collect();
    let mut lms = VotingLms::new(lms, VotingConfig::no_votes(2)).unwrap();
    let object = mug();
    let cloud = object.sample(20_000, &mut rng);
    let body_from_model = sample_uniform_rotation(&mut rng);
    let path = surface_walk(&cloud, 60, &mut rng);
    let away = 1..16;
    let (mut was_no_match, mut recovered_at) = (false, None);
    for (t, p) in path.iter().enumerate() {
        let state = state_of(p, &body_from_model, &object_position());
        let mut second = state.clone();
        if away.contains(&t) {
            second.location = second
                .location
                .map(|x| x + cmp_messages::Vec3::new(1.0, 0.0, 0.0));
        }
        assert!(
            !lms.step(&[state, second]).unwrap().done,
            "ended at step {t}"
        );
        let lm1 = &lms.lms()[1];
        let state = lm1.individual_state();
        if state == Some(TerminalState::NoMatch) {
            assert!(recovered_at.is_none(), "no_match again at step {t}");
            was_no_match = true;
        } else if was_no_match && recovered_at.is_none() {
            recovered_at = Some(t);
        }
        if t >= away.end && !lm1.possible_matches().is_empty() {
            assert_ne!(
                state,
                Some(TerminalState::NoMatch),
                "step {t}: {:?} possible, still no_match",
                lm1.possible_matches()
            );
        }
    }
    assert!(was_no_match, "LM 1 never reached no_match");
    let recovered_at = recovered_at.expect("LM 1 left no_match");
    eprintln!("LM 1 left no_match at step {recovered_at}");
    assert!(recovered_at >= away.end);
}

/// An LM whose patch has not processed a feature yet is not `no_match` (Monty starts
/// with every object possible), so it neither ends the episode as "all no_match" nor
/// labels a timed-out episode `no_match`.
#[test]
fn an_lm_that_never_processed_is_not_no_match() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let store = memory(&mut rng);
    let lms = (0..2)
        .map(|_| LearningModule::new(symmetry_only(usize::MAX), store.clone()).unwrap())
        .collect();
    let mut lms = VotingLms::new(lms, VotingConfig::default()).unwrap();
    let object = mug();
    let cloud = object.sample(20_000, &mut rng);
    let body_from_model = sample_uniform_rotation(&mut rng);
    for p in surface_walk(&cloud, 30, &mut rng) {
        let state = state_of(&p, &body_from_model, &object_position());
        let second = location_only(state.clone());
        assert!(!lms.step(&[state, second]).unwrap().done);
        assert_ne!(
            lms.lms()[1].individual_state(),
            Some(TerminalState::NoMatch)
        );
    }
    assert!(lms.matching_steps() > 5);
    let detections = lms.time_out();
    assert_eq!(detections[1].terminal_state, TerminalState::TimeOut);
    assert_eq!(lms.lms()[1].lm_steps(), 0);
}
