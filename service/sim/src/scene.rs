//! The world the sensors look at: the terrain and the sun.

use crate::sun::Sun;
use crate::terrain::Terrain;

/// What every sensor model may observe besides the lander's own truth.
#[derive(Debug, Clone)]
pub struct Scene {
    pub terrain: Terrain,
    pub sun: Sun,
}
