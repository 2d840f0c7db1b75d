//! # armo-core
//!
//! The pure-Rust core of armo: an articulated mouse body model, forward kinematics and linear
//! blend skinning with hand-derived reverse-mode gradients, and model files (glTF 2.0).
//! No Python here; `armo-py` wraps this crate for the `armo` package.
//!
//! The body model (see `docs/ARCHITECTURE.md` in the repository for the whole method):
//!
//! ```text
//! G_j  = Π_{i ∈ A(j)} [ exp(θ_i) exp(θ*_i) | α_i J*_i ; 0 0 0 1 ]     (A(j): root … j)
//! G*_j = Π_{i ∈ A(j)} [ exp(θ*_i)          | J*_i     ; 0 0 0 1 ]
//! M'_i = Σ_j W_ij G_j (G*_j)^{-1} [M*_i; 1]        M_i = σ M'_i + γ
//! P_k  = mean of M_i over i ∈ V_k
//! ```
//!
#![warn(missing_docs)]

pub mod adam;
pub mod body_model;
pub mod camera;

pub mod default_model;
pub mod error;
pub mod fit;
pub mod gltf_io;
pub mod kinematics;
pub mod objective;
pub mod params;
pub mod point_cloud;
pub mod point_mesh;
pub mod pose;
pub mod rasterizer;
pub mod rotation;
pub mod shapes;
pub mod skinning;
pub mod triangulation;

pub use body_model::{BodyModel, BodyModelParts, Keypoint, KeypointSource, VertexInfluences};
pub use error::{ArmoError, Result};
pub use params::Params;
