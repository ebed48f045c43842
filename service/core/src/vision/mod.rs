//! Vision: optical flow from the descent camera and what follows from it.
//!
//! - [`image`]: [`GrayImage`], the float grey image every stage works on, from camera pixels.
//! - [`pyramid`]: the Gaussian image pyramid with Scharr gradients, built once per frame.
//! - [`features`]: points to track: Shi-Tomasi corners or a regular grid.
//! - [`lk`]: iterative pyramidal Lucas-Kanade with a forward-backward check, a status and an
//!   error per track.
//! - [`motion`]: frame-to-frame motion (homography or affine) fitted to tracks by RANSAC.
//! - [`ego`]: surface velocity in the map frame and time to contact, from tracks, attitude,
//!   altitude and the camera intrinsics.

pub mod ego;
pub mod features;
pub mod image;
pub mod lk;
pub mod motion;
pub mod pyramid;

pub use image::{GrayImage, ImageError};
pub use lk::{LkParams, Track, TrackStatus};
pub use pyramid::Pyramid;
