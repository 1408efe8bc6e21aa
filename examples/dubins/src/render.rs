//! Bird's-eye RGB observations. The arena fills the image, +y up, so row 0
//! is the top edge (`y = ARENA_HALF_WIDTH`). The car is a body disk with a
//! heading marker in front of it, so both position and heading can be read
//! off one frame; a Markov encoder needs nothing else.
//!
//! Pixels are box-filtered over a `supersample x supersample` grid. One step
//! moves the car by 0.05 m (about half a pixel at 32 px) and turns it by at
//! most 0.0625 rad, so without this a step would often leave the image
//! unchanged and the control would be invisible to a world model.

use std::ops::Range;

use ndarray::Array3;

use crate::sim::{State, World, ARENA_HALF_WIDTH};
use crate::{Error, Result};

pub const BACKGROUND: [u8; 3] = [235, 235, 235];
pub const OBSTACLE: [u8; 3] = [40, 40, 40];
pub const BODY: [u8; 3] = [30, 80, 220];
pub const MARKER: [u8; 3] = [240, 130, 20];

/// Sized in metres so that at 32 px (0.094 m per pixel) the body is 2.3 px
/// and the marker 1.6 px across.
pub const BODY_RADIUS: f64 = 0.11;
pub const MARKER_RADIUS: f64 = 0.075;
/// Distance from the body centre to the marker centre along the heading.
/// The disks touch without overlapping, so neither hides part of the other
/// and each colour's centroid is its disk's centre.
pub const MARKER_OFFSET: f64 = BODY_RADIUS + MARKER_RADIUS;

/// Whether the whole car, body and marker, lies inside the arena and so
/// inside the picture. Within `MARKER_OFFSET + MARKER_RADIUS` of the edge a
/// car headed outwards would show its marker clipped or not at all, and its
/// heading, the only thing a control changes in one step, would be lost.
pub fn in_view(s: &State) -> bool {
    let (mx, my) = (
        s.x + MARKER_OFFSET * s.theta.cos(),
        s.y + MARKER_OFFSET * s.theta.sin(),
    );
    let inside =
        |x: f64, y: f64, r: f64| x.abs() + r <= ARENA_HALF_WIDTH && y.abs() + r <= ARENA_HALF_WIDTH;
    inside(s.x, s.y, BODY_RADIUS) && inside(mx, my, MARKER_RADIUS)
}

pub const DEFAULT_SIZE: usize = 32;
/// 8 x 8: with 4 x 4, one frame in twelve shows no change when the heading
/// turns by 0.05 rad; with 8 x 8 none does down to 0.0125 rad.
pub const DEFAULT_SUPERSAMPLE: usize = 8;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderConfig {
    /// Width and height in pixels.
    pub size: usize,
    /// Samples per pixel along each axis.
    pub supersample: usize,
}

impl Default for RenderConfig {
    fn default() -> Self {
        RenderConfig {
            size: DEFAULT_SIZE,
            supersample: DEFAULT_SUPERSAMPLE,
        }
    }
}

impl RenderConfig {
    pub fn validate(&self) -> Result<()> {
        if !(8..=1024).contains(&self.size) {
            return Err(Error::config(format!(
                "image size {} is out of range: give 8 to 1024 pixels",
                self.size
            )));
        }
        if !(1..=16).contains(&self.supersample) {
            return Err(Error::config(format!(
                "supersampling {} is out of range: give 1 to 16 samples per pixel side",
                self.supersample
            )));
        }
        Ok(())
    }
}

/// Renders states; keeps the background and obstacle, which never move,
/// pre-rendered so a frame only resamples the pixels around the car.
#[derive(Debug, Clone)]
pub struct Renderer {
    config: RenderConfig,
    obstacle: Disk,
    background: Vec<u8>,
}

#[derive(Debug, Clone, Copy)]
struct Disk {
    x: f64,
    y: f64,
    r: f64,
}

/// How a disk meets a pixel, judged from the pixel's centre and half
/// diagonal, with a little slack so rounding never misjudges an edge.
enum Meets {
    Misses,
    Covers,
    Partly,
}

enum Pixel {
    Keep,
    Fill([u8; 3]),
    Sample,
}

impl Disk {
    fn contains(&self, x: f64, y: f64) -> bool {
        let (dx, dy) = (x - self.x, y - self.y);
        dx * dx + dy * dy <= self.r * self.r
    }

    fn meets(&self, x: f64, y: f64, half_diagonal: f64) -> Meets {
        const SLACK: f64 = 1e-9;
        let d = (x - self.x).hypot(y - self.y);
        if d > self.r + half_diagonal + SLACK {
            Meets::Misses
        } else if d + half_diagonal + SLACK < self.r {
            Meets::Covers
        } else {
            Meets::Partly
        }
    }
}

impl Renderer {
    /// The paper's world: the obstacle drawn at radius
    /// [`crate::sim::UNSAFE_RADIUS`].
    pub fn new(config: RenderConfig) -> Result<Renderer> {
        Renderer::for_world(config, &World::default())
    }

    /// Draws `world`'s obstacle, so a larger unsafe disk shows as a larger
    /// dark disk.
    pub fn for_world(config: RenderConfig, world: &World) -> Result<Renderer> {
        config.validate()?;
        world.validate()?;
        let obstacle = Disk {
            x: 0.0,
            y: 0.0,
            r: world.obstacle_radius,
        };
        let n = config.size;
        let mut background = vec![0; n * n * 3];
        resample(
            config,
            &mut background,
            0..n,
            0..n,
            |_, _| Pixel::Sample,
            |x, y| {
                if obstacle.contains(x, y) {
                    OBSTACLE
                } else {
                    BACKGROUND
                }
            },
        );
        Ok(Renderer {
            config,
            obstacle,
            background,
        })
    }

    /// Radius of the obstacle it draws, m.
    pub fn obstacle_radius(&self) -> f64 {
        self.obstacle.r
    }

    pub fn config(&self) -> RenderConfig {
        self.config
    }

    pub fn size(&self) -> usize {
        self.config.size
    }

    /// Bytes of one frame, `size * size * 3`.
    pub fn frame_len(&self) -> usize {
        self.background.len()
    }

    /// Side of one pixel in metres.
    pub fn pixel_metres(&self) -> f64 {
        pixel_metres(self.config.size)
    }

    /// Continuous image coordinates `(column, row)` of a point; pixel `(c, r)`
    /// spans `[c, c+1) x [r, r+1)`, so its centre is at `(c + 0.5, r + 0.5)`.
    pub fn world_to_image(&self, x: f64, y: f64) -> (f64, f64) {
        let p = self.pixel_metres();
        ((x + ARENA_HALF_WIDTH) / p, (ARENA_HALF_WIDTH - y) / p)
    }

    pub fn image_to_world(&self, column: f64, row: f64) -> (f64, f64) {
        image_to_world(self.config.size, column, row)
    }

    /// A frame as `[size, size, 3]`, row 0 at the top.
    pub fn render(&self, state: &State) -> Array3<u8> {
        let mut frame = vec![0; self.frame_len()];
        self.render_into(state, &mut frame);
        let n = self.config.size;
        Array3::from_shape_vec((n, n, 3), frame).expect("a frame holds size * size * 3 bytes")
    }

    /// Writes a frame, row-major `[row][column][rgb]`, into `out`.
    ///
    /// # Panics
    /// When `out` is not [`Renderer::frame_len`] bytes long.
    pub fn render_into(&self, state: &State, out: &mut [u8]) {
        assert_eq!(
            out.len(),
            self.frame_len(),
            "frame buffer of the wrong size"
        );
        out.copy_from_slice(&self.background);
        let body = Disk {
            x: state.x,
            y: state.y,
            r: BODY_RADIUS,
        };
        let marker = Disk {
            x: state.x + MARKER_OFFSET * state.theta.cos(),
            y: state.y + MARKER_OFFSET * state.theta.sin(),
            r: MARKER_RADIUS,
        };
        let (columns, rows) = self.pixels_touching(&[&body, &marker]);
        // Most pixels of the box are wholly outside both disks or wholly
        // inside one; sampling those would give exactly what is already
        // there or the disk's colour, so only the edge pixels are sampled.
        let half_diagonal = self.pixel_metres() * std::f64::consts::FRAC_1_SQRT_2;
        let shortcut = |x: f64, y: f64| match (
            marker.meets(x, y, half_diagonal),
            body.meets(x, y, half_diagonal),
        ) {
            (Meets::Covers, _) => Pixel::Fill(MARKER),
            (Meets::Misses, Meets::Covers) => Pixel::Fill(BODY),
            (Meets::Misses, Meets::Misses) => Pixel::Keep,
            _ => Pixel::Sample,
        };
        resample(self.config, out, rows, columns, shortcut, |x, y| {
            if marker.contains(x, y) {
                MARKER
            } else if body.contains(x, y) {
                BODY
            } else if self.obstacle.contains(x, y) {
                OBSTACLE
            } else {
                BACKGROUND
            }
        });
    }

    /// The columns and rows whose pixels can meet one of the disks, clipped
    /// to the image.
    fn pixels_touching(&self, disks: &[&Disk]) -> (Range<usize>, Range<usize>) {
        let n = self.config.size as f64;
        let p = self.pixel_metres();
        let (mut c0, mut c1, mut r0, mut r1) = (n, 0.0f64, n, 0.0f64);
        for disk in disks {
            let (c, r) = self.world_to_image(disk.x, disk.y);
            let extent = disk.r / p;
            c0 = c0.min(c - extent);
            c1 = c1.max(c + extent);
            r0 = r0.min(r - extent);
            r1 = r1.max(r + extent);
        }
        let clip = |lo: f64, hi: f64| {
            let lo = lo.floor().clamp(0.0, n) as usize;
            let hi = (hi.floor() + 1.0).clamp(0.0, n) as usize;
            lo..hi.max(lo)
        };
        (clip(c0, c1), clip(r0, r1))
    }
}

fn pixel_metres(size: usize) -> f64 {
    2.0 * ARENA_HALF_WIDTH / size as f64
}

fn image_to_world(size: usize, column: f64, row: f64) -> (f64, f64) {
    let p = pixel_metres(size);
    (column * p - ARENA_HALF_WIDTH, ARENA_HALF_WIDTH - row * p)
}

/// Box-filters `colour_at` over the sample grid of each pixel in the given
/// rows and columns, unless `shortcut`, given the pixel's centre, knows the
/// result. Integer sums and rounding keep the result exactly reproducible,
/// and a pixel the car does not reach comes out byte-equal to the
/// pre-rendered background.
fn resample(
    config: RenderConfig,
    out: &mut [u8],
    rows: Range<usize>,
    columns: Range<usize>,
    shortcut: impl Fn(f64, f64) -> Pixel,
    colour_at: impl Fn(f64, f64) -> [u8; 3],
) {
    let n = config.size;
    let k = config.supersample;
    let samples = (k * k) as u32;
    for row in rows {
        for column in columns.clone() {
            let at = (row * n + column) * 3;
            let (cx, cy) = image_to_world(n, column as f64 + 0.5, row as f64 + 0.5);
            match shortcut(cx, cy) {
                Pixel::Keep => continue,
                Pixel::Fill(colour) => {
                    out[at..at + 3].copy_from_slice(&colour);
                    continue;
                }
                Pixel::Sample => {}
            }
            let mut sum = [0u32; 3];
            for i in 0..k {
                for j in 0..k {
                    let (x, y) = image_to_world(
                        n,
                        column as f64 + (j as f64 + 0.5) / k as f64,
                        row as f64 + (i as f64 + 0.5) / k as f64,
                    );
                    for (s, c) in sum.iter_mut().zip(colour_at(x, y)) {
                        *s += u32::from(c);
                    }
                }
            }
            for (o, s) in out[at..at + 3].iter_mut().zip(sum) {
                *o = ((s + samples / 2) / samples) as u8;
            }
        }
    }
}
