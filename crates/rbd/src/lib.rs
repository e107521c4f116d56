//! Rigid-body dynamics for URDF robots (Pinocchio conventions).
