//! The one rule for names that become a path component, an iceoryx2
//! service or node name, or a zenoh key chunk: run, job, species and worker
//! names all go through [`Name`], so a name that trains in process also
//! runs as a process graph and on a worker.

use std::ffi::OsStr;
use std::fmt;
use std::path::Path;
use std::str::FromStr;

/// A checked name: 1–[`Name::MAX_LEN`] ASCII letters, digits, `-`, `_` and
/// `.`, not starting with `.` (so never `.`, `..` or a hidden file) or `-`
/// (it would read as a flag in an argv), and holding no separator. It reads and writes as a plain string (TOML, JSON,
/// argv), checked on the way in.
#[derive(
    Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(try_from = "String", into = "String")]
pub struct Name(String);

/// Why a string is not a [`Name`]; its message states the whole rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("name {given:?} {why}; a name is 1–64 ASCII letters, digits, `-`, `_` and `.`, not starting with `.` or `-`")]
pub struct NameError {
    /// The text given (cut at 100 characters for the message).
    pub given: String,
    /// Which part of the rule it breaks.
    pub why: String,
}

impl Name {
    /// The longest name: a job name appears in iceoryx2 service and node
    /// names (`pedigree/<job>/actions/<id>-<pid>`), which have a length cap
    /// of their own, and in paths several levels deep.
    pub const MAX_LEN: usize = 64;

    /// Checks `text` against the rule.
    pub fn new(text: impl Into<String>) -> Result<Name, NameError> {
        let text = text.into();
        let refuse = |why: String| NameError {
            given: text.chars().take(100).collect(),
            why,
        };
        if text.is_empty() {
            return Err(refuse("is empty".into()));
        }
        if text.len() > Name::MAX_LEN {
            return Err(refuse(format!("is {} bytes long", text.len())));
        }
        if let Some(c) = text
            .chars()
            .find(|&c| !(c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.'))
        {
            let what = match c {
                '/' | '\\' => "a path separator".to_string(),
                c if c.is_whitespace() => "white space".to_string(),
                c => format!("{c:?}"),
            };
            return Err(refuse(format!("holds {what}")));
        }
        if let Some(c) = text.chars().next().filter(|c| matches!(c, '.' | '-')) {
            return Err(refuse(format!("starts with `{c}`")));
        }
        Ok(Name(text))
    }

    /// The name as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// This name with `suffix` appended (e.g. a worker's job name
    /// `<run>-j3a1`). When the whole would be too long, the name is cut
    /// and an 8-digit hash of all of it keeps two long names that share
    /// their start apart: `<start>-<hash><suffix>`.
    pub fn with_suffix(&self, suffix: &str) -> Result<Name, NameError> {
        let whole = format!("{}{suffix}", self.0);
        if whole.len() <= Name::MAX_LEN {
            return Name::new(whole);
        }
        let hash = format!("-{:08x}", fnv1a(self.0.as_bytes()) as u32);
        let room = Name::MAX_LEN
            .checked_sub(hash.len() + suffix.len())
            .filter(|&room| room > 0)
            .ok_or_else(|| NameError {
                given: whole.chars().take(100).collect(),
                why: format!("has a suffix of {} bytes, too long to add", suffix.len()),
            })?;
        // Names are ASCII, so any byte index is a character boundary.
        Name::new(format!("{}{hash}{suffix}", &self.0[..room]))
    }
}

/// FNV-1a, 64-bit: a stable hash (std's is randomised per process), so a
/// cut name is the same on every host and in every run.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for Name {
    type Err = NameError;
    fn from_str(s: &str) -> Result<Name, NameError> {
        Name::new(s)
    }
}

impl TryFrom<String> for Name {
    type Error = NameError;
    fn try_from(s: String) -> Result<Name, NameError> {
        Name::new(s)
    }
}

impl From<Name> for String {
    fn from(n: Name) -> String {
        n.0
    }
}

impl std::ops::Deref for Name {
    type Target = str;
    fn deref(&self) -> &str {
        &self.0
    }
}

impl AsRef<str> for Name {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

impl AsRef<OsStr> for Name {
    fn as_ref(&self) -> &OsStr {
        OsStr::new(&self.0)
    }
}

impl AsRef<Path> for Name {
    fn as_ref(&self) -> &Path {
        Path::new(&self.0)
    }
}

impl PartialEq<str> for Name {
    fn eq(&self, other: &str) -> bool {
        self.0 == other
    }
}

impl PartialEq<&str> for Name {
    fn eq(&self, other: &&str) -> bool {
        self.0 == *other
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Component;

    #[test]
    fn names_of_every_kind_in_use_are_accepted() {
        for n in [
            "lifelong",
            "g2-j14",
            "sweep-standard-j12a1",
            "parent.flat-0.00",
            "fr.exp-t27.s1",
            "node1-lab-4711",
            "a",
            &"x".repeat(Name::MAX_LEN),
        ] {
            let name = Name::new(n).unwrap();
            assert_eq!(name.as_str(), n);
            // One plain path component, nothing else.
            let parts: Vec<_> = Path::new(name.as_str()).components().collect();
            assert_eq!(parts, [Component::Normal(OsStr::new(n))]);
        }
    }

    #[test]
    fn each_refusal_says_why_and_states_the_rule() {
        let long = "x".repeat(Name::MAX_LEN + 1);
        for (text, why) in [
            ("", "is empty"),
            (".", "starts with `.`"),
            ("..", "starts with `.`"),
            (".hidden", "starts with `.`"),
            ("-x", "starts with `-`"),
            ("a/b", "a path separator"),
            ("..\\b", "a path separator"),
            ("a b", "white space"),
            ("a\nb", "white space"),
            ("a+b", "'+'"),
            ("név", "'é'"),
            (long.as_str(), "is 65 bytes long"),
        ] {
            let e = Name::new(text).unwrap_err();
            let message = e.to_string();
            assert!(message.contains(why), "{text:?}: {message}");
            assert!(message.contains("a name is 1–64"), "{message}");
        }
    }

    #[test]
    fn a_suffix_that_would_overflow_cuts_the_name_and_keeps_long_names_apart() {
        let short = Name::new("lifelong").unwrap();
        assert_eq!(
            short.with_suffix("-j3a1").unwrap().as_str(),
            "lifelong-j3a1"
        );
        let a = Name::new(format!("{}a", "x".repeat(63))).unwrap();
        let b = Name::new(format!("{}b", "x".repeat(63))).unwrap();
        let (ja, jb) = (
            a.with_suffix("-j3a1").unwrap(),
            b.with_suffix("-j3a1").unwrap(),
        );
        assert_eq!(ja.len(), Name::MAX_LEN);
        assert!(ja.ends_with("-j3a1"), "{ja}");
        assert_ne!(ja, jb);
        // The same on every call (and host): the hash is not randomised.
        assert_eq!(a.with_suffix("-j3a1").unwrap(), ja);
        assert!(short.with_suffix("/x").is_err());
        assert!(short.with_suffix(&"y".repeat(60)).is_err());
    }

    /// The rule's promises over many strings drawn from the characters
    /// that matter (the fuzz target `name` does the same from any bytes).
    #[test]
    fn whatever_is_accepted_is_one_path_component_that_is_not_a_flag() {
        let alphabet: Vec<char> = "aaaa0000--__..ZZ/\\ \t\n+:*é~".chars().collect();
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut accepted = 0;
        for _ in 0..20_000 {
            let len = (next() % 70) as usize;
            let text: String = (0..len)
                .map(|_| alphabet[(next() % alphabet.len() as u64) as usize])
                .collect();
            let Ok(name) = Name::new(text.as_str()) else {
                continue;
            };
            accepted += 1;
            let parts: Vec<_> = Path::new(name.as_str()).components().collect();
            assert_eq!(parts, [Component::Normal(OsStr::new(&text))], "{text:?}");
            assert!(
                !text.starts_with('-') && text.len() <= Name::MAX_LEN,
                "{text:?}"
            );
            let job = name
                .with_suffix(&format!("-j{}a{}", u64::MAX, u32::MAX))
                .unwrap();
            assert!(job.len() <= Name::MAX_LEN, "{job}");
        }
        assert!(accepted > 100, "only {accepted} names were drawn");
    }

    #[test]
    fn it_reads_and_writes_as_a_plain_string() {
        #[derive(serde::Serialize, serde::Deserialize)]
        struct Job {
            name: Name,
        }
        let job: Job = toml::from_str("name = \"g1-j2\"").unwrap();
        assert_eq!(job.name, "g1-j2");
        assert_eq!(toml::to_string(&job).unwrap().trim(), "name = \"g1-j2\"");
        let e = toml::from_str::<Job>("name = \"..\"")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("starts with `.`"), "{e}");
    }
}
