//! Typed errors. Each variant names the offending URDF element.

use thiserror::Error;

/// Errors of URDF import and model building.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum UrdfError {
    #[error("cannot read URDF file {path}: {message}")]
    Io { path: String, message: String },
    #[error("URDF parse error: {0}")]
    Parse(String),
    #[error("joint `{joint}` has unknown type `{kind}`")]
    UnknownJointType { joint: String, kind: String },
    #[error(
        "joint `{joint}` has type `{kind}`, which is not supported (revolute, continuous, prismatic, fixed)"
    )]
    UnsupportedJointType { joint: String, kind: String },
    #[error("joint `{joint}` refers to missing link `{link}`")]
    MissingLink { joint: String, link: String },
    #[error("link `{0}` is defined twice")]
    DuplicateLink(String),
    #[error("joint `{0}` is defined twice")]
    DuplicateJoint(String),
    #[error("link `{link}` is the child of two joints (`{first}` and `{second}`)")]
    MultipleParents {
        link: String,
        first: String,
        second: String,
    },
    #[error("kinematic cycle through link `{0}`")]
    Cycle(String),
    #[error("the URDF has several root links (`{0}` and `{1}`)")]
    MultipleRoots(String, String),
    #[error("the URDF has no link")]
    Empty,
    #[error("link `{link}` has an invalid inertia: {reason}")]
    InvalidInertia { link: String, reason: &'static str },
    #[error("joint `{joint}` has a zero-length axis")]
    ZeroAxis { joint: String },
    #[error("joint `{joint}` has invalid limits: {reason}")]
    InvalidLimits { joint: String, reason: &'static str },
}

/// Lookup errors on a built model.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ModelError {
    #[error("unknown frame `{0}`")]
    UnknownFrame(String),
    #[error("unknown joint `{0}`")]
    UnknownJoint(String),
}
