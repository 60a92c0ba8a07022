//! Training windows cut from episodes: (s_t, a_t..a_{t+L-1}, s_{t+H}) for the hierarchical
//! policy and (s, a, r, s', a', done) transitions for the Q-function.
//!
//! Ends of episodes are explicit: a goal past the last frame is clamped to the last frame (the
//! episode's final state is where it was going), and actions past the last frame are masked out
//! of the loss rather than padded with invented ones.

use super::{Episode, Normalizer};

/// All windows of a set of episodes, normalised, flattened row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Windows {
    pub len: usize,
    pub state_size: usize,
    pub skill_horizon: usize,
    pub continuous_actions: usize,
    /// `[len, state]`
    pub states: Vec<f32>,
    /// `[len, state]`: s_{min(t+H, T-1)}
    pub goals: Vec<f32>,
    /// `[len, L, continuous]`: normalised continuous actions, zero where masked
    pub actions: Vec<f32>,
    /// `[len, L]`: 1 for a close command, 0 for open (0 where masked); empty for an action
    /// without a gripper
    pub gripper_close: Vec<f32>,
    /// `[len, L]`: 1 where a_{t+k} exists
    pub mask: Vec<f32>,
    /// `[len, action]`: the raw-size normalised action a_t (continuous normalised, gripper as is)
    pub first_action: Vec<f32>,
}

/// Gripper commands above this are "close" (the environments use `> 0` as close).
pub fn gripper_closes(command: f32) -> bool {
    command > 0.0
}

impl Windows {
    /// Cuts every window of every episode, with goal horizon H and skill horizon L.
    pub fn cut(episodes: &[&Episode], norm: &Normalizer, goal_horizon: usize, skill_horizon: usize) -> Self {
        let c = norm.continuous_actions();
        let state_size = norm.observation_mean.len();
        let mut w = Windows {
            len: 0,
            state_size,
            skill_horizon,
            continuous_actions: c,
            states: vec![],
            goals: vec![],
            actions: vec![],
            gripper_close: vec![],
            mask: vec![],
            first_action: vec![],
        };
        for episode in episodes {
            let frames = &episode.frames;
            let last = frames.len() - 1;
            for t in 0..frames.len() {
                norm.observation(&frames[t].observation, &mut w.states);
                norm.observation(&frames[(t + goal_horizon).min(last)].observation, &mut w.goals);
                for k in 0..skill_horizon {
                    match frames.get(t + k) {
                        Some(f) => {
                            norm.continuous_action(&f.action[..c], &mut w.actions);
                            if norm.gripper {
                                w.gripper_close.push(gripper_closes(f.action[c]) as u8 as f32);
                            }
                            w.mask.push(1.0);
                        }
                        None => {
                            w.actions.extend(std::iter::repeat_n(0.0, c));
                            if norm.gripper {
                                w.gripper_close.push(0.0);
                            }
                            w.mask.push(0.0);
                        }
                    }
                }
                norm.continuous_action(&frames[t].action[..c], &mut w.first_action);
                w.first_action.extend_from_slice(&frames[t].action[c..]);
                w.len += 1;
            }
        }
        w
    }
}

/// Transitions for offline Q-learning with reward 1 on the step that reaches success.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Transitions {
    pub len: usize,
    /// `[len, state]`, normalised
    pub states: Vec<f32>,
    /// `[len, action]`, continuous normalised, gripper as is
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_states: Vec<f32>,
    /// The action taken in the next state (SARSA-style target; the last frame repeats its own).
    pub next_actions: Vec<f32>,
    /// 1 where the episode ends after this step.
    pub dones: Vec<f32>,
}

impl Transitions {
    pub fn from_episodes(episodes: &[&Episode], norm: &Normalizer) -> Self {
        let c = norm.continuous_actions();
        let mut t = Transitions { len: 0, states: vec![], actions: vec![], rewards: vec![], next_states: vec![], next_actions: vec![], dones: vec![] };
        let push_action = |out: &mut Vec<f32>, a: &[f32]| {
            norm.continuous_action(&a[..c], out);
            out.extend_from_slice(&a[c..]);
        };
        for episode in episodes {
            let frames = &episode.frames;
            for (i, f) in frames.iter().enumerate() {
                let Some(next) = frames.get(i + 1).or(f.done.then_some(f)) else {
                    // Cut off by a time limit, not ended: no successor and no outcome to learn
                    // from (ThriftyDAgger drops these too).
                    continue;
                };
                norm.observation(&f.observation, &mut t.states);
                push_action(&mut t.actions, &f.action);
                norm.observation(&next.observation, &mut t.next_states);
                push_action(&mut t.next_actions, &next.action);
                t.rewards.push(f.success as u8 as f32);
                t.dones.push(f.done as u8 as f32);
                t.len += 1;
            }
        }
        t
    }

    /// Appends `other`'s rows.
    pub fn extend(&mut self, other: &Transitions) {
        self.states.extend_from_slice(&other.states);
        self.actions.extend_from_slice(&other.actions);
        self.rewards.extend_from_slice(&other.rewards);
        self.next_states.extend_from_slice(&other.next_states);
        self.next_actions.extend_from_slice(&other.next_actions);
        self.dones.extend_from_slice(&other.dones);
        self.len += other.len;
    }

    /// A flat little-endian encoding (a header of counts, then every column's f32 values), for
    /// a preparation stage to cache the rows it trained on.
    pub fn to_bytes(&self) -> Vec<u8> {
        let columns = [&self.states, &self.actions, &self.rewards, &self.next_states, &self.next_actions, &self.dones];
        let mut out = Vec::with_capacity(8 * 7 + 4 * columns.iter().map(|c| c.len()).sum::<usize>());
        out.extend_from_slice(TRANSITIONS_MAGIC);
        out.extend_from_slice(&(self.len as u64).to_le_bytes());
        for c in columns {
            out.extend_from_slice(&(c.len() as u64).to_le_bytes());
        }
        for c in columns {
            for v in c.iter() {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    }

    /// Reads [`Transitions::to_bytes`] of rows `state_width` and `action_width` wide; `None` for
    /// anything else (a truncated or foreign file, or one whose columns do not hold `len` rows of
    /// those widths, which `td_loss` would slice past).
    pub fn from_bytes(bytes: &[u8], state_width: usize, action_width: usize) -> Option<Self> {
        let rest = bytes.strip_prefix(TRANSITIONS_MAGIC)?;
        let word = |i: usize| -> Option<usize> { Some(u64::from_le_bytes(rest.get(8 * i..8 * i + 8)?.try_into().ok()?) as usize) };
        let len = word(0)?;
        let counts: Vec<usize> = (1..=6).map(word).collect::<Option<_>>()?;
        let mut at: usize = 8 * 7;
        let mut columns = Vec::with_capacity(6);
        for n in counts {
            let raw = rest.get(at..at.checked_add(n.checked_mul(4)?)?)?;
            columns.push(raw.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))).collect::<Vec<f32>>());
            at += 4 * n;
        }
        let [states, actions, rewards, next_states, next_actions, dones]: [Vec<f32>; 6] = columns.try_into().ok()?;
        let rows = |column: &[f32], width: usize| len.checked_mul(width) == Some(column.len());
        let whole = at == rest.len()
            && rows(&rewards, 1)
            && rows(&dones, 1)
            && rows(&states, state_width)
            && rows(&next_states, state_width)
            && rows(&actions, action_width)
            && rows(&next_actions, action_width);
        whole.then_some(Self { len, states, actions, rewards, next_states, next_actions, dones })
    }
}

const TRANSITIONS_MAGIC: &[u8; 8] = b"PATOTR01";

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Frame;

    #[test]
    fn transitions_round_trip_through_bytes_and_refuse_a_truncated_file() {
        let t = Transitions::from_episodes(&[&episode(5), &episode(3)], &identity());
        let bytes = t.to_bytes();
        let back = Transitions::from_bytes(&bytes, 2, 2).unwrap();
        assert_eq!((back.len, &back.states, &back.next_actions, &back.dones), (t.len, &t.states, &t.next_actions, &t.dones));
        assert!(Transitions::from_bytes(&bytes[..bytes.len() - 1], 2, 2).is_none());
        assert!(Transitions::from_bytes(b"not transitions", 2, 2).is_none());
        // Self-consistent counts of the wrong width: refused, not sliced past later.
        assert!(Transitions::from_bytes(&bytes, 3, 2).is_none());
        assert!(Transitions::from_bytes(&bytes, 2, 1).is_none());
        let mut short = t.clone();
        short.states.truncate(short.states.len() - 2);
        short.next_states.truncate(short.next_states.len() - 2);
        assert!(Transitions::from_bytes(&short.to_bytes(), 2, 2).is_none());
        let mut joined = t.clone();
        joined.extend(&back);
        assert_eq!((joined.len, joined.rewards.len()), (2 * t.len, 2 * t.len));
    }

    fn episode(n: usize) -> Episode {
        let frames = (0..n).map(|i| Frame::demonstration(vec![i as f32, 10.0 * i as f32], vec![0.1 * i as f32, if i % 2 == 0 { 1.0 } else { -1.0 }], "reach".into(), i + 1 == n)).collect();
        Episode { task: "t".into(), seed: None, success: true, frames }
    }

    fn identity() -> Normalizer {
        Normalizer { observation_mean: vec![0.0; 2], observation_std: vec![1.0; 2], action_mean: vec![0.0], action_std: vec![1.0], gripper: true }
    }

    #[test]
    fn goals_are_clamped_and_actions_past_the_end_masked() {
        let ep = episode(5);
        let w = Windows::cut(&[&ep], &identity(), 3, 4);
        assert_eq!(w.len, 5);
        // t = 0: goal s_3, all four actions exist.
        assert_eq!(&w.goals[0..2], &[3.0, 30.0]);
        assert_eq!(&w.mask[0..4], &[1.0; 4]);
        assert_eq!(&w.actions[0..4], &[0.0, 0.1, 0.2, 0.3].map(|v: f32| v));
        assert_eq!(&w.gripper_close[0..4], &[1.0, 0.0, 1.0, 0.0]);
        // t = 3: goal clamped to the last frame s_4, only a_3 and a_4 exist.
        assert_eq!(&w.goals[6..8], &[4.0, 40.0]);
        assert_eq!(&w.mask[12..16], &[1.0, 1.0, 0.0, 0.0]);
        assert_eq!(&w.actions[14..16], &[0.0, 0.0], "masked actions are zero, not invented");
        // t = 4: the last frame is its own goal.
        assert_eq!(&w.goals[8..10], &[4.0, 40.0]);
        assert_eq!(&w.mask[16..20], &[1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn transitions_reward_success_and_end_at_the_last_frame() {
        let ep = episode(3);
        let t = Transitions::from_episodes(&[&ep], &identity());
        assert_eq!(t.len, 3);
        assert_eq!(t.rewards, vec![0.0, 0.0, 1.0]);
        assert_eq!(t.dones, vec![0.0, 0.0, 1.0]);
        assert_eq!(&t.next_states[0..2], &[1.0, 10.0]);
        assert_eq!(&t.next_actions[0..2], &[0.1, -1.0]);
    }

    #[test]
    fn an_episode_cut_off_by_the_time_limit_loses_only_its_last_step() {
        let mut ep = episode(3);
        let last = ep.frames.last_mut().unwrap();
        (last.done, last.success) = (false, false);
        let t = Transitions::from_episodes(&[&ep], &identity());
        // The last step has no successor and no outcome: it is dropped, not a failure.
        assert_eq!(t.len, 2);
        assert_eq!(t.dones, vec![0.0, 0.0]);
        assert_eq!(t.rewards, vec![0.0, 0.0]);
    }
}
