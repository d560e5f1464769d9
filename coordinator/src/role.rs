//! What a process of a run does.

use strata_proto::v1;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    Learner,
    Actor,
}

impl Role {
    /// The name in the registry, in log file names and in events.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Learner => "learner",
            Role::Actor => "actor",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        [Role::Learner, Role::Actor]
            .into_iter()
            .find(|r| r.as_str() == s)
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl From<Role> for v1::Role {
    fn from(role: Role) -> Self {
        match role {
            Role::Learner => v1::Role::Learner,
            Role::Actor => v1::Role::Actor,
        }
    }
}

impl TryFrom<v1::Role> for Role {
    type Error = v1::Role;

    fn try_from(role: v1::Role) -> Result<Self, Self::Error> {
        match role {
            v1::Role::Learner => Ok(Role::Learner),
            v1::Role::Actor => Ok(Role::Actor),
            other => Err(other),
        }
    }
}
