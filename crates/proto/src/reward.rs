//! The reward terms, listed once. The weights a config gives them
//! ([`RewardWeights`], `[env.task.reward]`), the weighted values one env
//! step produced ([`RewardTerms`]) and their names ([`RewardTerm`]: config
//! keys, validation, the episode files' columns) all come from the one
//! list at the bottom of this file. Adding a term is a line there plus its
//! formula in the sim's step (which builds a [`RewardTerms`] field by
//! field, so it does not compile until the formula is there).

use serde::{Deserialize, Serialize};

/// Declares the terms: for each, its doc (the weight's meaning), its
/// field name, its enum variant and its default weight.
macro_rules! reward_terms {
    ($( $(#[doc = $doc:literal])* $field:ident => $variant:ident = $default:expr; )*) => {
        /// One reward term.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum RewardTerm {
            $( $(#[doc = $doc])* $variant, )*
        }

        impl RewardTerm {
            /// Every term, in the order of [`RewardTerms::values`] and of
            /// the episode files' columns.
            pub const ALL: [RewardTerm; COUNT] = [$(RewardTerm::$variant),*];

            /// The term's name: its key in `[env.task.reward]` and its
            /// column in an episode file.
            pub fn name(self) -> &'static str {
                match self {
                    $(RewardTerm::$variant => stringify!($field),)*
                }
            }
        }

        /// The number of reward terms.
        const COUNT: usize = [$(stringify!($field)),*].len();

        /// Weights of the reward terms. All but `fetch` and `termination`
        /// are rates, multiplied by the policy time step (as legged_gym
        /// does), so they do not depend on dt.
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct RewardWeights {
            $( $(#[doc = $doc])* pub $field: f32, )*
        }

        impl Default for RewardWeights {
            fn default() -> Self {
                RewardWeights { $($field: $default,)* }
            }
        }

        impl RewardWeights {
            /// The weight of `term`.
            pub fn get(&self, term: RewardTerm) -> f32 {
                match term {
                    $(RewardTerm::$variant => self.$field,)*
                }
            }
        }

        /// The reward terms of one env step, each already weighted (their
        /// sum is the step's reward); a penalty is ≤ 0.
        #[derive(Debug, Clone, Copy, Default, PartialEq)]
        pub struct RewardTerms {
            $(
                #[doc = concat!("The weighted `", stringify!($field), "` term (see [`RewardWeights::", stringify!($field), "`]).")]
                pub $field: f32,
            )*
        }

        impl RewardTerms {
            /// The terms in [`RewardTerm::ALL`]'s order.
            pub fn values(&self) -> [f32; COUNT] {
                [$(self.$field),*]
            }

            /// The value of `term`.
            pub fn get(&self, term: RewardTerm) -> f32 {
                match term {
                    $(RewardTerm::$variant => self.$field,)*
                }
            }
        }
    };
}

impl RewardTerms {
    /// The reward: the sum of the terms, added in [`RewardTerm::ALL`]'s
    /// order (a fixed order, so a reward is the same bit for bit wherever
    /// it is summed).
    pub fn total(&self) -> f32 {
        let v = self.values();
        v[1..].iter().fold(v[0], |sum, &x| sum + x)
    }
}

reward_terms! {
    /// Bonus per fetched treat.
    fetch => Fetch = 10.0;
    /// Per m/s of speed toward the treat.
    progress => Progress = 4.0;
    /// Per second alive.
    alive => Alive = 1.0;
    /// Penalty per (N·m)² summed over joints.
    torque => Torque = 1e-4;
    /// Penalty per squared action change summed over joints.
    action_rate => ActionRate = 0.01;
    /// Penalty per squared horizontal component of projected gravity.
    orientation => Orientation = 1.0;
    /// One-off penalty when an episode terminates (falls, leaves the map);
    /// not applied on the time limit.
    termination => Termination = 5.0;
    /// Penalty per second per `robot.penalised` link touching the ground.
    link_contact => LinkContact = 1.0;
    /// legged_gym's feet air time, per second of swing beyond 0.5 s,
    /// paid on each foot's touchdown (a shorter swing costs as much);
    /// off by default. legged_gym weighs it 1 on every terrain, to lift
    /// the feet clear of what they would stumble on.
    feet_air_time => FeetAirTime = 0.0;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_term_has_one_name_one_weight_and_one_value() {
        let names: Vec<&str> = RewardTerm::ALL.iter().map(|t| t.name()).collect();
        let mut unique = names.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), names.len(), "{names:?}");
        // A config's keys are the terms' names.
        let toml_keys: toml::Table =
            toml::from_str(&toml::to_string(&RewardWeights::default()).unwrap()).unwrap();
        let mut keys: Vec<&str> = toml_keys.keys().map(String::as_str).collect();
        keys.sort();
        assert_eq!(keys, unique);
        // get() and values() read the field the name says.
        let terms = RewardTerms {
            link_contact: -2.0,
            fetch: 10.0,
            ..RewardTerms::default()
        };
        for (i, t) in RewardTerm::ALL.iter().enumerate() {
            assert_eq!(terms.get(*t), terms.values()[i], "{}", t.name());
        }
        assert_eq!(terms.get(RewardTerm::LinkContact), -2.0);
        assert_eq!(RewardWeights::default().get(RewardTerm::Fetch), 10.0);
        assert_eq!(terms.total(), 8.0);
    }
}
