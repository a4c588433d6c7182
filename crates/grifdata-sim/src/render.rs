//! A software rasterizer: an oblique camera over the table, painter's order (far to near),
//! flat shading with darker side faces, drop shadows, procedural table textures, sensor noise.

use crate::world::{FixtureKind, Rng, Scene, Shape, World, knob_position};

/// A camera image being drawn.
struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<f32>,
}

impl Canvas {
    fn blend(&mut self, x: usize, y: usize, rgb: [f64; 3], alpha: f64) {
        let i = (y * self.width + x) * 3;
        for c in 0..3 {
            let old = f64::from(self.pixels[i + c]);
            self.pixels[i + c] = (old * (1.0 - alpha) + rgb[c] * alpha) as f32;
        }
    }

    /// Fills a convex polygon.
    fn polygon(&mut self, points: &[[f64; 2]], rgb: [f64; 3], alpha: f64) {
        if points.len() < 3 {
            return;
        }
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in points {
            x0 = x0.min(p[0]);
            x1 = x1.max(p[0]);
            y0 = y0.min(p[1]);
            y1 = y1.max(p[1]);
        }
        let xs = (x0.floor().max(0.0) as usize)..(x1.ceil().min(self.width as f64) as usize);
        let ys = (y0.floor().max(0.0) as usize)..(y1.ceil().min(self.height as f64) as usize);
        // Orientation-independent inside test.
        let area: f64 = (0..points.len())
            .map(|i| {
                let (a, b) = (points[i], points[(i + 1) % points.len()]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        let sign = if area >= 0.0 { 1.0 } else { -1.0 };
        let edges: Vec<([f64; 2], [f64; 2])> = (0..points.len())
            .map(|i| (points[i], points[(i + 1) % points.len()]))
            .collect();
        let inside = |px: f64, py: f64| {
            edges.iter().all(|(a, b)| {
                sign * ((b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])) >= 0.0
            })
        };
        for y in ys {
            let py = y as f64 + 0.5;
            // Each edge's test is monotone in x (a subtraction and a product by a constant,
            // both monotone in floating point too), so a row's inside pixels are one run:
            // find its ends from both sides and fill between them, the same pixels the
            // test passes one by one.
            let Some(first) = xs.clone().find(|&x| inside(x as f64 + 0.5, py)) else {
                continue;
            };
            let last = xs
                .clone()
                .rev()
                .find(|&x| inside(x as f64 + 0.5, py))
                .unwrap_or(first);
            for x in first..=last {
                self.blend(x, y, rgb, alpha);
            }
        }
    }

    fn ellipse(&mut self, centre: [f64; 2], radii: [f64; 2], rgb: [f64; 3], alpha: f64) {
        let (rx, ry) = (radii[0].max(0.5), radii[1].max(0.5));
        let xs = ((centre[0] - rx).floor().max(0.0) as usize)
            ..((centre[0] + rx).ceil().min(self.width as f64) as usize);
        let ys = ((centre[1] - ry).floor().max(0.0) as usize)
            ..((centre[1] + ry).ceil().min(self.height as f64) as usize);
        for y in ys {
            let dy = (y as f64 + 0.5 - centre[1]) / ry;
            for x in xs.clone() {
                let dx = (x as f64 + 0.5 - centre[0]) / rx;
                if dx * dx + dy * dy <= 1.0 {
                    self.blend(x, y, rgb, alpha);
                }
            }
        }
    }
}

/// The camera projection of one frame.
struct Camera {
    scale: f64,
    u0: f64,
    v0: f64,
}

impl Camera {
    /// Framed so that the workspace (x -0.36..0.36, y 0.18..0.78) fills the image: its
    /// near edge at 93% of the height, its far edge near the top, about 90% of the width
    /// at the near edge. Objects are then several pixels across even at 64x64.
    fn new(width: usize, height: usize, jitter: [f64; 3]) -> Self {
        let (w, h) = (width as f64, height as f64);
        let k = w / 640.0;
        Self {
            scale: w * 1.25 * jitter[2],
            u0: w / 2.0 + jitter[0] * k,
            v0: h * 0.93 + w * 0.085 + jitter[1] * k,
        }
    }

    fn depth(y: f64) -> f64 {
        1.0 / (1.0 + 0.55 * (y - 0.15))
    }

    fn project(&self, p: [f64; 3]) -> [f64; 2] {
        let d = Self::depth(p[1]);
        [
            self.u0 + self.scale * p[0] * d,
            self.v0 - self.scale * ((p[1] - 0.12) * 1.15 + p[2] * 0.7) * d,
        ]
    }

    fn ground_radii(&self, y: f64, r: f64) -> [f64; 2] {
        let d = Self::depth(y);
        [self.scale * r * d, self.scale * r * 1.15 * d]
    }
}

fn shade(rgb: [f64; 3], k: f64) -> [f64; 3] {
    [rgb[0] * k, rgb[1] * k, rgb[2] * k]
}

/// A footprint rectangle at height `z`, rotated by `yaw`, as projected corners.
fn rect(cam: &Camera, c: [f64; 2], half: [f64; 2], yaw: f64, z: f64) -> Vec<[f64; 2]> {
    let (s, co) = yaw.sin_cos();
    [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
        .iter()
        .map(|k| {
            let (dx, dy) = (k[0] * half[0], k[1] * half[1]);
            cam.project([c[0] + dx * co - dy * s, c[1] + dx * s + dy * co, z])
        })
        .collect()
}

/// A box: side faces toward the camera, then the top.
fn solid_box(
    canvas: &mut Canvas,
    cam: &Camera,
    c: [f64; 2],
    half: [f64; 2],
    yaw: f64,
    z0: f64,
    z1: f64,
    rgb: [f64; 3],
    light: f64,
) {
    let bottom = rect(cam, c, half, yaw, z0);
    let top = rect(cam, c, half, yaw, z1);
    for i in 0..4 {
        let j = (i + 1) % 4;
        canvas.polygon(
            &[bottom[i], bottom[j], top[j], top[i]],
            shade(rgb, 0.68 * light),
            1.0,
        );
    }
    canvas.polygon(&top, shade(rgb, light), 1.0);
}

fn cylinder(
    canvas: &mut Canvas,
    cam: &Camera,
    c: [f64; 2],
    r: f64,
    z0: f64,
    z1: f64,
    rgb: [f64; 3],
    light: f64,
) {
    let radii = cam.ground_radii(c[1], r);
    let b = cam.project([c[0], c[1], z0]);
    let t = cam.project([c[0], c[1], z1]);
    canvas.ellipse(b, radii, shade(rgb, 0.62 * light), 1.0);
    canvas.polygon(
        &[
            [b[0] - radii[0], b[1]],
            [b[0] + radii[0], b[1]],
            [t[0] + radii[0], t[1]],
            [t[0] - radii[0], t[1]],
        ],
        shade(rgb, 0.72 * light),
        1.0,
    );
    canvas.ellipse(t, radii, shade(rgb, light), 1.0);
}

/// Renders `world` as interleaved RGB8, `width` x `height`. `noise_seed` varies the sensor
/// noise per frame.
#[must_use]
#[allow(
    clippy::too_many_lines,
    reason = "the scene's draw list in painter's order"
)]
pub fn render(
    world: &World,
    scene: &Scene,
    width: usize,
    height: usize,
    noise_seed: u64,
) -> Vec<u8> {
    let light = scene.light;
    let cam = Camera::new(width, height, world.camera);
    let mut canvas = Canvas {
        width,
        height,
        pixels: vec![0.0; width * height * 3],
    };
    // Wall and floor behind the table.
    let wall = match scene.theme {
        "kitchen" => [0.82, 0.80, 0.74],
        "sink" => [0.74, 0.80, 0.84],
        _ => [0.70, 0.70, 0.72],
    };
    for y in 0..height {
        let k = 0.85 + 0.15 * y as f64 / height as f64;
        for x in 0..width {
            canvas.blend(x, y, shade(wall, k * light), 1.0);
        }
    }
    // The table with its texture (in screen space, lighter toward the camera).
    let table = [
        cam.project([-0.48, 0.10, 0.0]),
        cam.project([0.48, 0.10, 0.0]),
        cam.project([0.48, 0.86, 0.0]),
        cam.project([-0.48, 0.86, 0.0]),
    ];
    canvas.polygon(&table, shade(scene.surface, light), 1.0);
    let top = table[2][1].max(0.0) as usize;
    for y in top..height {
        for x in 0..width {
            let pattern = match scene.texture {
                1 => {
                    ((y / 7) % 2) as f64 * 0.05 + ((x as f64 * 0.05 + y as f64 * 0.8).sin() * 0.02)
                }
                2 => f64::from(u8::from(x % 48 < 2 || y % 36 < 2)) * -0.12,
                3 => f64::from(u8::from((x / 40 + y / 30) % 2 == 0)) * 0.06,
                _ => 0.0,
            };
            if pattern != 0.0 {
                let i = (y * width + x) * 3;
                // Only on the table: compare with the plain table colour.
                let is_table = (0..3).all(|c| {
                    (f64::from(canvas.pixels[i + c]) - scene.surface[c] * light).abs() < 0.02
                });
                if is_table {
                    for c in 0..3 {
                        canvas.pixels[i + c] =
                            (f64::from(canvas.pixels[i + c]) * (1.0 + pattern)) as f32;
                    }
                }
            }
        }
    }
    // Fixtures, far to near.
    let mut order: Vec<usize> = (0..scene.fixtures.len()).collect();
    order.sort_by(|&a, &b| scene.fixtures[b].centre[1].total_cmp(&scene.fixtures[a].centre[1]));
    for &i in &order {
        let f = &scene.fixtures[i];
        match f.kind {
            FixtureKind::Sink => {
                canvas.polygon(
                    &rect(&cam, f.centre, f.half, 0.0, 0.0),
                    shade(f.rgb, light),
                    1.0,
                );
                let inner = [f.half[0] - 0.015, f.half[1] - 0.015];
                canvas.polygon(
                    &rect(&cam, f.centre, inner, 0.0, 0.0),
                    shade(f.rgb, 0.55 * light),
                    1.0,
                );
                let drain = cam.project([f.centre[0], f.centre[1], 0.0]);
                canvas.ellipse(
                    drain,
                    cam.ground_radii(f.centre[1], 0.012),
                    shade(f.rgb, 0.3),
                    1.0,
                );
            }
            FixtureKind::Stove => {
                solid_box(
                    &mut canvas,
                    &cam,
                    f.centre,
                    f.half,
                    0.0,
                    0.0,
                    0.01,
                    f.rgb,
                    light,
                );
                for k in 0..2 {
                    let burner = [
                        f.centre[0] + if k == 0 { -0.5 } else { 0.5 } * f.half[0],
                        f.centre[1] + 0.15 * f.half[1],
                    ];
                    let on = world.knobs[i][k] > 0.5;
                    let colour = if on {
                        [0.95, 0.25, 0.05]
                    } else {
                        [0.35, 0.35, 0.38]
                    };
                    canvas.ellipse(
                        cam.project([burner[0], burner[1], 0.011]),
                        cam.ground_radii(burner[1], 0.035),
                        shade(colour, light),
                        1.0,
                    );
                    canvas.ellipse(
                        cam.project([burner[0], burner[1], 0.011]),
                        cam.ground_radii(burner[1], 0.02),
                        shade(f.rgb, light),
                        1.0,
                    );
                    let p = knob_position(f, k);
                    let centre = cam.project([p[0], p[1], 0.012]);
                    canvas.ellipse(
                        centre,
                        cam.ground_radii(p[1], 0.012),
                        shade([0.85, 0.85, 0.85], light),
                        1.0,
                    );
                    let angle = world.knobs[i][k];
                    let tip = cam.project([
                        p[0] + 0.011 * angle.sin(),
                        p[1] + 0.011 * angle.cos(),
                        0.012,
                    ]);
                    canvas.polygon(
                        &[
                            [centre[0] - 1.0, centre[1]],
                            [centre[0] + 1.0, centre[1]],
                            [tip[0] + 1.0, tip[1]],
                            [tip[0] - 1.0, tip[1]],
                        ],
                        [0.1, 0.1, 0.1],
                        1.0,
                    );
                }
            }
            FixtureKind::Drawer => {
                solid_box(
                    &mut canvas,
                    &cam,
                    f.centre,
                    f.half,
                    0.0,
                    0.0,
                    0.03,
                    f.rgb,
                    light,
                );
                let open = world.drawer_open[i];
                if open > 0.02 {
                    let depth = 0.10 * open;
                    let c = [f.centre[0], f.centre[1] - f.half[1] - depth / 2.0];
                    solid_box(
                        &mut canvas,
                        &cam,
                        c,
                        [f.half[0] * 0.92, depth / 2.0],
                        0.0,
                        0.0,
                        0.03,
                        shade(f.rgb, 1.1),
                        light,
                    );
                    canvas.polygon(
                        &rect(&cam, c, [f.half[0] * 0.85, depth / 2.0 * 0.8], 0.0, 0.031),
                        shade(f.rgb, 0.45 * light),
                        1.0,
                    );
                }
                let handle = [f.centre[0], f.centre[1] - f.half[1] - 0.10 * open];
                solid_box(
                    &mut canvas,
                    &cam,
                    handle,
                    [0.03, 0.006],
                    0.0,
                    0.01,
                    0.025,
                    [0.2, 0.2, 0.2],
                    light,
                );
            }
            FixtureKind::Shelf => {
                solid_box(
                    &mut canvas,
                    &cam,
                    f.centre,
                    f.half,
                    0.0,
                    0.0,
                    0.06,
                    f.rgb,
                    light,
                );
            }
            FixtureKind::CuttingBoard
            | FixtureKind::Platter
            | FixtureKind::Tray
            | FixtureKind::Rack => {
                let h = if f.kind == FixtureKind::Tray {
                    0.02
                } else {
                    0.012
                };
                solid_box(
                    &mut canvas,
                    &cam,
                    f.centre,
                    f.half,
                    0.0,
                    0.0,
                    h,
                    f.rgb,
                    light,
                );
                if f.kind == FixtureKind::Tray || f.kind == FixtureKind::Rack {
                    let inner = [f.half[0] - 0.012, f.half[1] - 0.012];
                    canvas.polygon(
                        &rect(&cam, f.centre, inner, 0.0, h),
                        shade(f.rgb, 0.75 * light),
                        1.0,
                    );
                }
                if f.kind == FixtureKind::Rack {
                    for k in 0..5 {
                        let x = f.centre[0] - f.half[0] + (f64::from(k) + 0.5) * f.half[0] * 0.4;
                        solid_box(
                            &mut canvas,
                            &cam,
                            [x, f.centre[1]],
                            [0.003, f.half[1] - 0.01],
                            0.0,
                            h,
                            h + 0.03,
                            [0.5, 0.5, 0.52],
                            light,
                        );
                    }
                }
            }
        }
    }
    // Shadows, then objects far to near and bottom to top.
    let shadow_of = |canvas: &mut Canvas, p: [f64; 2], r: f64, height: f64| {
        let offset = [
            p[0] + scene.light_dir[0] * height * 6.0,
            p[1] + scene.light_dir[1] * height * 6.0,
        ];
        canvas.ellipse(
            cam.project([offset[0], offset[1], 0.0]),
            cam.ground_radii(offset[1], r * 1.1),
            [0.0, 0.0, 0.0],
            0.25,
        );
    };
    let mut objects: Vec<usize> = (0..world.objects.len()).collect();
    objects.sort_by(|&a, &b| {
        let (oa, ob) = (&world.objects[a], &world.objects[b]);
        ob.pos[1].total_cmp(&oa.pos[1]).then(oa.z.total_cmp(&ob.z))
    });
    for &i in &objects {
        let o = &world.objects[i];
        let base = o.kind.base();
        let rgb = crate::world::COLOURS[o.kind.colour].rgb;
        shadow_of(&mut canvas, o.pos, o.radius(), o.top());
        match base.shape {
            Shape::Round if o.lying => {
                solid_box(
                    &mut canvas,
                    &cam,
                    o.pos,
                    [base.height / 2.0, base.size * 0.9],
                    o.yaw,
                    o.z,
                    o.z + base.size * 1.8,
                    rgb,
                    light,
                );
            }
            Shape::Round => {
                cylinder(
                    &mut canvas,
                    &cam,
                    o.pos,
                    base.size,
                    o.z,
                    o.top(),
                    rgb,
                    light,
                );
                let t = cam.project([o.pos[0], o.pos[1], o.top()]);
                let inner = cam.ground_radii(o.pos[1], base.size * 0.7);
                if o.flipped {
                    // Upside down: the base ring shows.
                    canvas.ellipse(t, inner, shade(rgb, 0.45 * light), 1.0);
                } else if base.category == "container" {
                    canvas.ellipse(t, inner, shade(rgb, 0.35 * light), 1.0);
                }
            }
            Shape::Ring => {
                cylinder(
                    &mut canvas,
                    &cam,
                    o.pos,
                    base.size,
                    o.z,
                    o.top(),
                    rgb,
                    light,
                );
                let t = cam.project([o.pos[0], o.pos[1], o.top()]);
                if o.flipped {
                    canvas.ellipse(
                        t,
                        cam.ground_radii(o.pos[1], base.size * 0.45),
                        shade(rgb, 0.75 * light),
                        1.0,
                    );
                } else {
                    canvas.ellipse(
                        t,
                        cam.ground_radii(o.pos[1], base.size * 0.8),
                        shade(rgb, 0.4 * light),
                        1.0,
                    );
                }
            }
            Shape::Block => {
                let half = if base.noun == "bread" {
                    [base.size, base.size * 0.6]
                } else {
                    [base.size, base.size]
                };
                solid_box(
                    &mut canvas,
                    &cam,
                    o.pos,
                    half,
                    o.yaw,
                    o.z,
                    o.top(),
                    rgb,
                    light,
                );
                if o.flipped {
                    canvas.polygon(
                        &rect(&cam, o.pos, [half[0] * 0.5, half[1] * 0.5], o.yaw, o.top()),
                        shade(rgb, 0.5 * light),
                        1.0,
                    );
                }
            }
            Shape::Long => {
                let width = base.size
                    * if base.category == "utensil" {
                        0.16
                    } else {
                        0.35
                    };
                solid_box(
                    &mut canvas,
                    &cam,
                    o.pos,
                    [base.size, width],
                    o.yaw,
                    o.z,
                    o.top(),
                    rgb,
                    light,
                );
                if base.category == "utensil" {
                    let (s, c) = o.yaw.sin_cos();
                    let head = [
                        o.pos[0] + c * base.size * 0.75,
                        o.pos[1] + s * base.size * 0.75,
                    ];
                    canvas.ellipse(
                        cam.project([head[0], head[1], o.top()]),
                        cam.ground_radii(head[1], width * 2.0),
                        shade(rgb, light * 0.9),
                        1.0,
                    );
                }
            }
            Shape::Cloth => {
                let size = base.size;
                let w = size * (1.0 - 0.5 * o.folded);
                let c = [o.pos[0] - (size - w), o.pos[1]];
                solid_box(
                    &mut canvas,
                    &cam,
                    c,
                    [w, size * 0.75],
                    0.0,
                    o.z,
                    o.top(),
                    rgb,
                    light,
                );
                if o.folded > 0.5 {
                    let edge = [c[0] + w - 0.004, c[1]];
                    canvas.polygon(
                        &rect(&cam, edge, [0.004, size * 0.75], 0.0, o.top()),
                        shade(rgb, 0.6 * light),
                        1.0,
                    );
                } else {
                    for k in 0..3 {
                        let x = c[0] - w + (f64::from(k) + 1.0) * w / 2.0;
                        canvas.polygon(
                            &rect(&cam, [x, c[1]], [0.002, size * 0.75], 0.0, o.top()),
                            shade(rgb, 0.85 * light),
                            1.0,
                        );
                    }
                }
            }
        }
    }
    // The gripper: shadow, wrist, two fingers opened by the gripper state.
    let e = world.eef;
    shadow_of(&mut canvas, [e[0], e[1]], 0.03, e[2]);
    let wrist_top = [e[0], e[1] + 0.02, e[2] + 0.35];
    let a = cam.project([e[0], e[1], e[2] + 0.06]);
    let b = cam.project(wrist_top);
    let arm = [0.28, 0.29, 0.32];
    canvas.polygon(
        &[
            [a[0] - 9.0 * cam.scale / 600.0, a[1]],
            [a[0] + 9.0 * cam.scale / 600.0, a[1]],
            [b[0] + 12.0 * cam.scale / 600.0, b[1]],
            [b[0] - 12.0 * cam.scale / 600.0, b[1]],
        ],
        shade(arm, light),
        1.0,
    );
    solid_box(
        &mut canvas,
        &cam,
        [e[0], e[1]],
        [0.035, 0.015],
        e[5],
        e[2] + 0.04,
        e[2] + 0.06,
        [0.2, 0.2, 0.22],
        light,
    );
    let opening = 0.008 + 0.03 * world.gripper.clamp(0.0, 1.0);
    let (s, c) = e[5].sin_cos();
    for side in [-1.0, 1.0] {
        let p = [e[0] + side * opening * c, e[1] + side * opening * s];
        solid_box(
            &mut canvas,
            &cam,
            p,
            [0.005, 0.012],
            e[5],
            e[2],
            e[2] + 0.045,
            [0.62, 0.63, 0.66],
            light,
        );
    }
    // Sensor noise and quantization.
    let mut rng = Rng::new(noise_seed, 0);
    canvas
        .pixels
        .iter()
        .map(|v| {
            let noise = (rng.next_u64() % 7) as f64 - 3.0;
            (f64::from(*v) * 255.0 + noise).clamp(0.0, 255.0) as u8
        })
        .collect()
}
