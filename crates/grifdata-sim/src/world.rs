//! The tabletop world: scenes (fixtures, surfaces, lighting), the object catalog, the world
//! state, and a kinematic simulator that turns 7-D end-effector actions into state changes
//! (grasp, carry, place into containers, stack, push, knock over, drawers, knobs, flipping,
//! towel folding). Everything is deterministic.

pub use grifdata_format::rng::Rng;

/// An RGB colour with its name.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Colour {
    /// Name used in instructions.
    pub name: &'static str,
    /// Linear-ish sRGB, 0..1.
    pub rgb: [f64; 3],
}

/// The object colours.
pub const COLOURS: [Colour; 10] = [
    Colour {
        name: "red",
        rgb: [0.80, 0.12, 0.10],
    },
    Colour {
        name: "blue",
        rgb: [0.12, 0.25, 0.80],
    },
    Colour {
        name: "green",
        rgb: [0.15, 0.62, 0.20],
    },
    Colour {
        name: "yellow",
        rgb: [0.95, 0.82, 0.15],
    },
    Colour {
        name: "orange",
        rgb: [0.95, 0.50, 0.10],
    },
    Colour {
        name: "purple",
        rgb: [0.50, 0.18, 0.62],
    },
    Colour {
        name: "white",
        rgb: [0.92, 0.92, 0.90],
    },
    Colour {
        name: "black",
        rgb: [0.10, 0.10, 0.12],
    },
    Colour {
        name: "pink",
        rgb: [0.95, 0.55, 0.70],
    },
    Colour {
        name: "brown",
        rgb: [0.45, 0.28, 0.14],
    },
];

/// Top-view footprint of an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// Round (cups, fruit, cans): upright objects can be knocked over.
    Round,
    /// Box (blocks, sponges).
    Block,
    /// Long and thin (utensils, carrots, bananas).
    Long,
    /// A ring seen from above (bowls, pots): hollow, can be flipped.
    Ring,
    /// Flat cloth: can be folded.
    Cloth,
}

/// A kind of object before colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseKind {
    /// Noun used in instructions.
    pub noun: &'static str,
    /// Category (container, utensil, toy food, towel, other).
    pub category: &'static str,
    /// Footprint.
    pub shape: Shape,
    /// Footprint size (radius or half-length), metres.
    pub size: f64,
    /// Height, metres.
    pub height: f64,
    /// Colours it comes in (indices into [`COLOURS`]).
    pub colours: &'static [usize],
}

/// The catalog: every base kind times its colours is one object kind.
/// Base kinds of the full world's catalog: the first 26 of [`BASE_KINDS`]; the rest serve
/// only the blocks suite, so adding them leaves every full-world scene as it was.
pub const CATALOG_KINDS: usize = 26;

/// The base kinds: the catalog, then the blocks suite's own.
pub const BASE_KINDS: [BaseKind; 27] = [
    BaseKind {
        noun: "cup",
        category: "container",
        shape: Shape::Round,
        size: 0.030,
        height: 0.08,
        colours: &[0, 1, 2, 6],
    },
    BaseKind {
        noun: "mug",
        category: "container",
        shape: Shape::Round,
        size: 0.034,
        height: 0.07,
        colours: &[3, 7, 8],
    },
    BaseKind {
        noun: "bowl",
        category: "container",
        shape: Shape::Ring,
        size: 0.050,
        height: 0.05,
        colours: &[6, 1, 4, 2],
    },
    BaseKind {
        noun: "pot",
        category: "container",
        shape: Shape::Ring,
        size: 0.060,
        height: 0.07,
        colours: &[7, 0, 1],
    },
    BaseKind {
        noun: "can",
        category: "other",
        shape: Shape::Round,
        size: 0.026,
        height: 0.09,
        colours: &[0, 2, 6, 1],
    },
    BaseKind {
        noun: "bottle",
        category: "other",
        shape: Shape::Round,
        size: 0.024,
        height: 0.14,
        colours: &[2, 1, 6],
    },
    BaseKind {
        noun: "spoon",
        category: "utensil",
        shape: Shape::Long,
        size: 0.060,
        height: 0.015,
        colours: &[6, 1, 4],
    },
    BaseKind {
        noun: "fork",
        category: "utensil",
        shape: Shape::Long,
        size: 0.060,
        height: 0.015,
        colours: &[7, 0],
    },
    BaseKind {
        noun: "knife",
        category: "utensil",
        shape: Shape::Long,
        size: 0.070,
        height: 0.015,
        colours: &[7],
    },
    BaseKind {
        noun: "spatula",
        category: "utensil",
        shape: Shape::Long,
        size: 0.075,
        height: 0.02,
        colours: &[0, 7],
    },
    BaseKind {
        noun: "ladle",
        category: "utensil",
        shape: Shape::Long,
        size: 0.075,
        height: 0.02,
        colours: &[6, 5],
    },
    BaseKind {
        noun: "banana",
        category: "toy food",
        shape: Shape::Long,
        size: 0.060,
        height: 0.03,
        colours: &[3],
    },
    BaseKind {
        noun: "carrot",
        category: "toy food",
        shape: Shape::Long,
        size: 0.055,
        height: 0.03,
        colours: &[4],
    },
    BaseKind {
        noun: "corn",
        category: "toy food",
        shape: Shape::Long,
        size: 0.055,
        height: 0.035,
        colours: &[3],
    },
    BaseKind {
        noun: "eggplant",
        category: "toy food",
        shape: Shape::Long,
        size: 0.050,
        height: 0.04,
        colours: &[5],
    },
    BaseKind {
        noun: "apple",
        category: "toy food",
        shape: Shape::Round,
        size: 0.030,
        height: 0.06,
        colours: &[0, 2],
    },
    BaseKind {
        noun: "lemon",
        category: "toy food",
        shape: Shape::Round,
        size: 0.026,
        height: 0.05,
        colours: &[3],
    },
    BaseKind {
        noun: "tomato",
        category: "toy food",
        shape: Shape::Round,
        size: 0.026,
        height: 0.05,
        colours: &[0],
    },
    BaseKind {
        noun: "egg",
        category: "toy food",
        shape: Shape::Round,
        size: 0.020,
        height: 0.04,
        colours: &[6, 9],
    },
    BaseKind {
        noun: "bread",
        category: "toy food",
        shape: Shape::Block,
        size: 0.040,
        height: 0.04,
        colours: &[9],
    },
    BaseKind {
        noun: "block",
        category: "other",
        shape: Shape::Block,
        size: 0.025,
        height: 0.05,
        colours: &[0, 1, 2, 3, 5],
    },
    BaseKind {
        noun: "sponge",
        category: "other",
        shape: Shape::Block,
        size: 0.035,
        height: 0.025,
        colours: &[3, 2, 8, 1],
    },
    BaseKind {
        noun: "towel",
        category: "towel",
        shape: Shape::Cloth,
        size: 0.080,
        height: 0.01,
        colours: &[1, 0, 6, 2],
    },
    BaseKind {
        noun: "cloth",
        category: "towel",
        shape: Shape::Cloth,
        size: 0.070,
        height: 0.01,
        colours: &[8, 3],
    },
    BaseKind {
        noun: "plate",
        category: "container",
        shape: Shape::Ring,
        size: 0.055,
        height: 0.02,
        colours: &[6, 1, 3],
    },
    BaseKind {
        noun: "strawberry",
        category: "toy food",
        shape: Shape::Round,
        size: 0.020,
        height: 0.04,
        colours: &[0],
    },
    // The blocks suite's second shape, outside the catalog (see `CATALOG_KINDS`).
    BaseKind {
        noun: "ball",
        category: "toy",
        shape: Shape::Round,
        size: 0.025,
        height: 0.045,
        colours: &[0, 1, 2, 3],
    },
];

/// One object kind (a base kind in one colour).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectKind {
    /// Index into [`BASE_KINDS`].
    pub base: usize,
    /// Index into [`COLOURS`].
    pub colour: usize,
}

impl ObjectKind {
    /// The base kind.
    #[must_use]
    pub fn base(&self) -> &'static BaseKind {
        &BASE_KINDS[self.base]
    }
    /// "red cup".
    #[must_use]
    pub fn name(&self) -> String {
        format!("{} {}", COLOURS[self.colour].name, self.base().noun)
    }
}

/// Every object kind of the full world's catalog.
#[must_use]
pub fn object_kinds() -> Vec<ObjectKind> {
    BASE_KINDS[..CATALOG_KINDS]
        .iter()
        .enumerate()
        .flat_map(|(base, k)| {
            k.colours
                .iter()
                .map(move |&colour| ObjectKind { base, colour })
        })
        .collect()
}

/// A fixture kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FixtureKind {
    /// A sink basin: a container.
    Sink,
    /// A stove with two burners and two knobs.
    Stove,
    /// A drawer at the front edge; open amount in the state.
    Drawer,
    /// A shelf at the back: a surface.
    Shelf,
    /// A cutting board: a surface.
    CuttingBoard,
    /// A tray: a container.
    Tray,
    /// A dish rack: a container.
    Rack,
    /// A large plate on the table: a surface.
    Platter,
}

impl FixtureKind {
    /// Noun used in instructions.
    #[must_use]
    pub fn noun(self) -> &'static str {
        match self {
            Self::Sink => "sink",
            Self::Stove => "stove",
            Self::Drawer => "drawer",
            Self::Shelf => "shelf",
            Self::CuttingBoard => "cutting board",
            Self::Tray => "tray",
            Self::Rack => "dish rack",
            Self::Platter => "platter",
        }
    }
    /// True when objects go "in" it (else "on").
    #[must_use]
    pub fn is_container(self) -> bool {
        matches!(self, Self::Sink | Self::Drawer | Self::Tray | Self::Rack)
    }
}

/// A fixture placed in a scene: an axis-aligned rectangle on the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Fixture {
    /// What it is.
    pub kind: FixtureKind,
    /// Centre x, y.
    pub centre: [f64; 2],
    /// Half sizes x, y.
    pub half: [f64; 2],
    /// Colour.
    pub rgb: [f64; 3],
}

impl Fixture {
    /// True when `p` lies inside the footprint shrunk by `margin`.
    #[must_use]
    pub fn contains(&self, p: [f64; 2], margin: f64) -> bool {
        (p[0] - self.centre[0]).abs() <= self.half[0] - margin
            && (p[1] - self.centre[1]).abs() <= self.half[1] - margin
    }
}

/// Scene themes.
pub const THEMES: [&str; 3] = ["kitchen", "sink", "tabletop"];

/// A scene: layout, surface, fixtures, lighting.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Stable id, e.g. `kitchen_03`.
    pub id: String,
    /// Theme.
    pub theme: &'static str,
    /// Table colour.
    pub surface: [f64; 3],
    /// 0 plain, 1 wood stripes, 2 tiles, 3 checker.
    pub texture: u8,
    /// Fixtures.
    pub fixtures: Vec<Fixture>,
    /// Light brightness.
    pub light: f64,
    /// Light direction (shadow offset), x and y.
    pub light_dir: [f64; 2],
    /// Object kinds that appear here (indices into [`object_kinds`]).
    pub palette: Vec<usize>,
}

/// The number of built-in scenes of the full world (numbered 0 to 23).
pub const SCENES: usize = 24;

/// Scenes of the blocks suite, numbered after the full world's: [`SCENES`] to
/// [`ALL_SCENES`]` - 1`.
pub const BLOCKS_SCENES: usize = 4;

/// Every scene number, both worlds.
pub const ALL_SCENES: usize = SCENES + BLOCKS_SCENES;

/// The blocks suite's 8 object kinds, Language-Table's size of vocabulary: a block and a
/// ball in red, blue, green and yellow.
#[must_use]
pub fn blocks_kinds() -> [ObjectKind; 8] {
    let block = BASE_KINDS
        .iter()
        .position(|k| k.noun == "block")
        .unwrap_or(0);
    let ball = BASE_KINDS.len() - 1;
    let mut out = [ObjectKind { base: 0, colour: 0 }; 8];
    for (k, slot) in out.iter_mut().enumerate() {
        *slot = ObjectKind {
            base: if k < 4 { block } else { ball },
            colour: k % 4,
        };
    }
    out
}

/// A scene of the blocks suite (`index` in [`SCENES`]..[`ALL_SCENES`]): a bare table, no
/// fixtures, the suite's 8 kinds; scenes differ in table colour, texture and light.
fn blocks_scene(index: usize) -> Scene {
    let k = index - SCENES;
    let mut rng = Rng::new(0xB10C_0000 + k as u64, 0);
    let surfaces: [[f64; 3]; 4] = [
        [0.72, 0.60, 0.45],
        [0.80, 0.80, 0.78],
        [0.42, 0.48, 0.55],
        [0.65, 0.70, 0.62],
    ];
    Scene {
        id: format!("blocks_{:02}", k + 1),
        theme: "blocks",
        surface: surfaces[k % surfaces.len()],
        texture: (k % 2) as u8,
        fixtures: Vec::new(),
        light: rng.range(0.9, 1.05),
        light_dir: [rng.range(-0.02, 0.02), rng.range(0.005, 0.02)],
        palette: Vec::new(),
    }
}

/// The workspace: x in [-X, X], y in [Y0, Y1].
pub const WORKSPACE: [f64; 4] = [-0.36, 0.36, 0.18, 0.78];

/// Builds scene `index`: the full world's (0..[`SCENES`]) or the blocks suite's
/// ([`SCENES`]..[`ALL_SCENES`]).
#[must_use]
pub fn scene(index: usize) -> Scene {
    if index >= SCENES {
        return blocks_scene(index);
    }
    let theme = THEMES[index % 3];
    let mut rng = Rng::new(0x5CE7_E000 + index as u64, 0);
    let surfaces: [[f64; 3]; 8] = [
        [0.72, 0.60, 0.45],
        [0.55, 0.42, 0.30],
        [0.80, 0.80, 0.78],
        [0.42, 0.48, 0.55],
        [0.65, 0.70, 0.62],
        [0.85, 0.78, 0.62],
        [0.35, 0.33, 0.32],
        [0.60, 0.55, 0.62],
    ];
    let surface = surfaces[(index * 5 + 3) % surfaces.len()];
    let texture = (index % 4) as u8;
    let options: &[FixtureKind] = match theme {
        "kitchen" => &[
            FixtureKind::Stove,
            FixtureKind::Drawer,
            FixtureKind::CuttingBoard,
            FixtureKind::Shelf,
            FixtureKind::Tray,
        ],
        "sink" => &[
            FixtureKind::Sink,
            FixtureKind::Rack,
            FixtureKind::Drawer,
            FixtureKind::Platter,
            FixtureKind::CuttingBoard,
        ],
        _ => &[
            FixtureKind::Tray,
            FixtureKind::Platter,
            FixtureKind::Shelf,
            FixtureKind::CuttingBoard,
            FixtureKind::Drawer,
        ],
    };
    // Three or four fixtures in distinct slots: back-left, back-right, front-left, front-right.
    let count = 3 + index % 2;
    let mut kinds: Vec<FixtureKind> = vec![options[0]];
    let mut rest: Vec<FixtureKind> = options[1..].to_vec();
    while kinds.len() < count && !rest.is_empty() {
        kinds.push(rest.remove(rng.index(rest.len())));
    }
    let mut slots = vec![[-0.22, 0.64], [0.22, 0.64], [-0.22, 0.32], [0.22, 0.32]];
    let shift = index % 4;
    slots.rotate_left(shift);
    let mut fixtures = Vec::new();
    for (kind, slot) in kinds.into_iter().zip(slots) {
        let (half, rgb, centre) = match kind {
            FixtureKind::Sink => ([0.12, 0.09], [0.62, 0.64, 0.68], slot),
            FixtureKind::Stove => ([0.12, 0.09], [0.18, 0.18, 0.2], slot),
            FixtureKind::Drawer => (
                [0.11, 0.05],
                [0.50, 0.36, 0.22],
                [slot[0], WORKSPACE[2] + 0.05],
            ),
            FixtureKind::Shelf => (
                [0.13, 0.05],
                [0.58, 0.50, 0.42],
                [slot[0], WORKSPACE[3] - 0.04],
            ),
            FixtureKind::CuttingBoard => ([0.09, 0.06], [0.78, 0.62, 0.40], slot),
            FixtureKind::Tray => ([0.09, 0.07], [0.25, 0.45, 0.55], slot),
            FixtureKind::Rack => ([0.09, 0.07], [0.70, 0.70, 0.72], slot),
            FixtureKind::Platter => ([0.08, 0.08], [0.92, 0.90, 0.86], slot),
        };
        let jitter = [rng.range(-0.02, 0.02), rng.range(-0.015, 0.015)];
        fixtures.push(Fixture {
            kind,
            centre: [centre[0] + jitter[0], centre[1] + jitter[1]],
            half,
            rgb,
        });
    }
    let kinds = object_kinds();
    let mut palette: Vec<usize> = (0..kinds.len()).collect();
    // Each scene uses 14 kinds, so scenes differ in what they hold.
    for i in (1..palette.len()).rev() {
        palette.swap(i, rng.index(i + 1));
    }
    palette.truncate(14);
    palette.sort_unstable();
    Scene {
        id: format!("{theme}_{:02}", index / 3 + 1),
        theme,
        surface,
        texture,
        fixtures,
        light: rng.range(0.85, 1.1),
        light_dir: [rng.range(-0.02, 0.02), rng.range(0.005, 0.02)],
        palette,
    }
}

/// An object in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Kind.
    pub kind: ObjectKind,
    /// Position x, y (table plane).
    pub pos: [f64; 2],
    /// Height of its base above the table.
    pub z: f64,
    /// Rotation about z.
    pub yaw: f64,
    /// Lying on its side (knocked over).
    pub lying: bool,
    /// Upside down.
    pub flipped: bool,
    /// Folded fraction (cloth), 0..1.
    pub folded: f64,
    /// Fixture it is in or on.
    pub inside: Option<usize>,
    /// Object it is stacked on.
    pub on: Option<usize>,
}

impl Object {
    /// Footprint radius.
    #[must_use]
    pub fn radius(&self) -> f64 {
        let base = self.kind.base();
        match base.shape {
            Shape::Long => base.size * 0.45,
            Shape::Cloth => base.size * (1.0 - 0.45 * self.folded),
            _ if self.lying => base.height * 0.5,
            _ => base.size,
        }
    }
    /// Height of the top.
    #[must_use]
    pub fn top(&self) -> f64 {
        let base = self.kind.base();
        let h = if self.lying {
            base.size * 2.0
        } else {
            base.height
        };
        let h = if base.shape == Shape::Cloth {
            h * (1.0 + self.folded)
        } else {
            h
        };
        self.z + h
    }
}

/// What the gripper holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Held {
    /// Nothing.
    Nothing,
    /// An object, with the gripper-to-object offset and the roll at grasp time.
    Object {
        /// Object index.
        index: usize,
        /// Object z minus gripper z at grasp.
        dz: f64,
        /// Roll at grasp.
        roll0: f64,
        /// Object position minus gripper position at grasp (cloth edge grasp).
        offset: [f64; 2],
        /// Fold at grasp (cloth).
        fold0: f64,
    },
    /// The drawer handle of fixture `index`, with the y offset and open amount at grasp.
    Drawer {
        /// Fixture index.
        index: usize,
        /// Gripper y at grasp.
        y0: f64,
        /// Open amount at grasp.
        open0: f64,
    },
    /// Stove knob `knob` of fixture `index`, with the yaw at grasp.
    Knob {
        /// Fixture index.
        index: usize,
        /// Knob 0 or 1.
        knob: usize,
        /// Yaw at grasp.
        yaw0: f64,
        /// Knob angle at grasp.
        angle0: f64,
    },
}

/// The complete world state.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// Scene index.
    pub scene: usize,
    /// Objects.
    pub objects: Vec<Object>,
    /// Gripper pose: x, y, z, roll, pitch, yaw.
    pub eef: [f64; 6],
    /// Gripper opening, 1 open .. 0 closed.
    pub gripper: f64,
    /// What is held.
    pub held: Held,
    /// Drawer open amount (0..1) per fixture (0 for others).
    pub drawer_open: Vec<f64>,
    /// Knob angles (radians, 0 = off) per fixture, two knobs each.
    pub knobs: Vec<[f64; 2]>,
    /// Camera jitter: shift x, shift y (pixels at 640 wide), zoom.
    pub camera: [f64; 3],
}

/// Home pose of the gripper.
pub const HOME: [f64; 6] = [0.0, 0.30, 0.22, std::f64::consts::PI, 0.0, 0.0];

impl World {
    /// A random arrangement of `scene` (4 to 6 objects, some already in or on fixtures).
    #[must_use]
    pub fn random(scene_index: usize, rng: &mut Rng) -> Self {
        if scene_index >= SCENES {
            return Self::random_blocks(scene_index, rng);
        }
        let scene = scene(scene_index);
        let kinds = object_kinds();
        let n = 4 + rng.index(3);
        let mut objects: Vec<Object> = Vec::new();
        let mut attempts = 0;
        while objects.len() < n && attempts < 200 {
            attempts += 1;
            // Same-kind distractors: sometimes repeat a base kind in another colour.
            let kind = if !objects.is_empty() && rng.chance(0.3) {
                let prev: &Object = &objects[rng.index(objects.len())];
                let base = prev.kind.base;
                let colours = BASE_KINDS[base].colours;
                ObjectKind {
                    base,
                    colour: colours[rng.index(colours.len())],
                }
            } else {
                kinds[scene.palette[rng.index(scene.palette.len())]]
            };
            if objects.iter().any(|o| o.kind == kind) {
                continue;
            }
            let in_fixture = rng.chance(0.3) && !scene.fixtures.is_empty();
            let (pos, inside) = if in_fixture {
                let f = rng.index(scene.fixtures.len());
                let fx = &scene.fixtures[f];
                if fx.kind == FixtureKind::Stove || fx.kind == FixtureKind::Drawer {
                    (random_free_spot(&scene, &objects, rng), None)
                } else {
                    let p = [
                        fx.centre[0] + rng.range(-0.5, 0.5) * fx.half[0],
                        fx.centre[1] + rng.range(-0.5, 0.5) * fx.half[1],
                    ];
                    (p, Some(f))
                }
            } else {
                (random_free_spot(&scene, &objects, rng), None)
            };
            if objects
                .iter()
                .any(|o| dist(o.pos, pos) < o.radius() + kind.base().size + 0.01)
            {
                continue;
            }
            let shape = kind.base().shape;
            objects.push(Object {
                kind,
                pos,
                z: fixture_floor(&scene, inside),
                yaw: if shape == Shape::Long {
                    rng.range(0.0, std::f64::consts::PI)
                } else {
                    0.0
                },
                lying: false,
                flipped: false,
                folded: if shape == Shape::Cloth && rng.chance(0.4) {
                    1.0
                } else {
                    0.0
                },
                inside,
                on: None,
            });
        }
        let drawer_open = scene
            .fixtures
            .iter()
            .map(|f| {
                if f.kind == FixtureKind::Drawer && rng.chance(0.5) {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        let knobs = scene
            .fixtures
            .iter()
            .map(|f| {
                if f.kind == FixtureKind::Stove {
                    [
                        if rng.chance(0.3) { 1.5 } else { 0.0 },
                        if rng.chance(0.3) { 1.5 } else { 0.0 },
                    ]
                } else {
                    [0.0, 0.0]
                }
            })
            .collect();
        Self::arranged(scene_index, objects, drawer_open, knobs, rng)
    }

    /// A world of these objects and fixture states with the gripper open near its home
    /// pose and the camera jittered (in that order from `rng`).
    fn arranged(
        scene_index: usize,
        objects: Vec<Object>,
        drawer_open: Vec<f64>,
        knobs: Vec<[f64; 2]>,
        rng: &mut Rng,
    ) -> Self {
        let mut eef = HOME;
        eef[0] += rng.range(-0.05, 0.05);
        eef[1] += rng.range(-0.03, 0.03);
        Self {
            scene: scene_index,
            objects,
            eef,
            gripper: 1.0,
            held: Held::Nothing,
            drawer_open,
            knobs,
            camera: [
                rng.range(-12.0, 12.0),
                rng.range(-8.0, 8.0),
                rng.range(0.96, 1.04),
            ],
        }
    }

    /// A random arrangement of a blocks-suite scene: 4 or 5 of the suite's 8 kinds, each at
    /// most once, all on the bare table and far enough apart that a push moves one alone.
    fn random_blocks(scene_index: usize, rng: &mut Rng) -> Self {
        let mut kinds = blocks_kinds().to_vec();
        for i in (1..kinds.len()).rev() {
            kinds.swap(i, rng.index(i + 1));
        }
        let n = 4 + rng.index(2);
        let mut objects: Vec<Object> = Vec::new();
        for kind in kinds {
            if objects.len() == n {
                break;
            }
            for _ in 0..100 {
                // Inside the push targets' bounds with room for a 0.12 m push one way.
                let pos = [rng.range(-0.2, 0.2), rng.range(0.32, 0.62)];
                if objects.iter().all(|o| dist(o.pos, pos) > 0.09) {
                    objects.push(Object {
                        kind,
                        pos,
                        z: 0.0,
                        yaw: 0.0,
                        lying: false,
                        flipped: false,
                        folded: 0.0,
                        inside: None,
                        on: None,
                    });
                    break;
                }
            }
        }
        Self::arranged(scene_index, objects, Vec::new(), Vec::new(), rng)
    }

    /// The scene.
    #[must_use]
    pub fn scene(&self) -> Scene {
        scene(self.scene)
    }

    /// The 7-D state: x, y, z, roll, pitch, yaw, gripper.
    #[must_use]
    pub fn state(&self) -> [f64; 7] {
        let e = self.eef;
        [e[0], e[1], e[2], e[3], e[4], e[5], self.gripper]
    }

    /// Applies one 7-D action (deltas of x, y, z, roll, pitch, yaw; absolute gripper command,
    /// 1 open and 0 closed) over one control step.
    pub fn step(&mut self, action: &[f64; 7], scene: &Scene) {
        let before = self.eef;
        for (i, value) in self.eef.iter_mut().enumerate() {
            let limit = if i < 3 { 0.06 } else { 0.5 };
            *value += action[i].clamp(-limit, limit);
        }
        self.eef[0] = self.eef[0].clamp(WORKSPACE[0], WORKSPACE[1]);
        self.eef[1] = self.eef[1].clamp(WORKSPACE[2] - 0.14, WORKSPACE[3]);
        self.eef[2] = self.eef[2].clamp(0.005, 0.30);
        let was_open = self.gripper > 0.5;
        self.gripper += (action[6].clamp(0.0, 1.0) - self.gripper) * 0.8;
        let open = self.gripper > 0.5;
        if was_open && !open {
            self.grasp(scene);
        } else if !was_open && open {
            self.release(scene);
        }
        self.carry();
        self.push_contacts(before, scene);
    }

    fn grasp(&mut self, scene: &Scene) {
        let g = [self.eef[0], self.eef[1]];
        let z = self.eef[2];
        // Drawer handles sit at the drawer's front edge; knobs at the stove's front.
        for (i, f) in scene.fixtures.iter().enumerate() {
            if f.kind == FixtureKind::Drawer {
                let handle = [
                    f.centre[0],
                    f.centre[1] - f.half[1] - 0.10 * self.drawer_open[i],
                ];
                if dist(g, handle) < 0.04 && z < 0.06 {
                    self.held = Held::Drawer {
                        index: i,
                        y0: g[1],
                        open0: self.drawer_open[i],
                    };
                    return;
                }
            }
            if f.kind == FixtureKind::Stove {
                for k in 0..2 {
                    if dist(g, knob_position(f, k)) < 0.03 && z < 0.06 {
                        self.held = Held::Knob {
                            index: i,
                            knob: k,
                            yaw0: self.eef[5],
                            angle0: self.knobs[i][k],
                        };
                        return;
                    }
                }
            }
        }
        // The topmost object under the fingers.
        let mut best: Option<(usize, f64)> = None;
        for (i, o) in self.objects.iter().enumerate() {
            let reach = o.radius().max(0.02) + 0.015;
            if dist(g, o.pos) < reach
                && z <= o.top() + 0.02
                && z >= o.z - 0.02
                && best.is_none_or(|(_, top)| o.top() > top)
            {
                best = Some((i, o.top()));
            }
        }
        if let Some((index, _)) = best {
            let o = &self.objects[index];
            // A cloth is held by its edge: remember where, to fold by the drag distance.
            let offset = if o.kind.base().shape == Shape::Cloth {
                g
            } else {
                [o.pos[0] - g[0], o.pos[1] - g[1]]
            };
            self.held = Held::Object {
                index,
                dz: o.z - z,
                roll0: self.eef[3],
                offset,
                fold0: o.folded,
            };
            // Whatever was stacked on it stays where it is; it leaves its fixture or stack.
            let o = &mut self.objects[index];
            o.on = None;
        }
    }

    fn release(&mut self, scene: &Scene) {
        if let Held::Object { index, roll0, .. } = self.held {
            let turned = (self.eef[3] - roll0).abs() > 1.2;
            let pos = self.objects[index].pos;
            let is_cloth = self.objects[index].kind.base().shape == Shape::Cloth;
            // Placed into the fixture or onto the object below, else the table.
            let fixture = scene.fixtures.iter().position(|f| {
                f.kind != FixtureKind::Stove
                    && f.contains(pos, 0.0)
                    && (f.kind != FixtureKind::Drawer
                        || self.drawer_open
                            [scene.fixtures.iter().position(|x| x == f).unwrap_or(0)]
                            > 0.5)
            });
            let below = (0..self.objects.len())
                .filter(|&j| {
                    j != index && dist(self.objects[j].pos, pos) < self.objects[j].radius() * 0.9
                })
                .max_by(|&a, &b| self.objects[a].top().total_cmp(&self.objects[b].top()));
            let o = &mut self.objects[index];
            if turned && !is_cloth {
                o.flipped = !o.flipped;
            }
            if is_cloth {
                o.folded = o.folded.round();
            }
            match (below, fixture) {
                (Some(j), _) => {
                    let (top, inside) = (self.objects[j].top(), self.objects[j].inside);
                    let o = &mut self.objects[index];
                    o.on = Some(j);
                    o.z = top;
                    o.inside = inside;
                }
                (None, f) => {
                    o.inside = f;
                    o.on = None;
                    o.z = fixture_floor(scene, f);
                }
            }
        }
        self.held = Held::Nothing;
    }

    fn carry(&mut self) {
        let g = [self.eef[0], self.eef[1]];
        match self.held {
            Held::Object {
                index,
                dz,
                offset,
                fold0,
                ..
            } => {
                let z = self.eef[2];
                let o = &mut self.objects[index];
                if o.kind.base().shape == Shape::Cloth {
                    // Dragging a cloth edge along -x folds it, along +x unfolds it.
                    let travel = (offset[0] - g[0]) / (o.kind.base().size * 1.4);
                    o.folded = (fold0 + travel).clamp(0.0, 1.0);
                } else {
                    o.pos = [g[0] + offset[0] * 0.3, g[1] + offset[1] * 0.3];
                    o.z = (z + dz).max(0.0);
                    o.inside = None;
                }
            }
            Held::Drawer { index, y0, open0 } => {
                self.drawer_open[index] = (open0 + (y0 - g[1]) / 0.10).clamp(0.0, 1.0);
            }
            Held::Knob {
                index,
                knob,
                yaw0,
                angle0,
            } => {
                self.knobs[index][knob] = (angle0 + (self.eef[5] - yaw0)).clamp(0.0, 1.6);
            }
            Held::Nothing => {}
        }
    }

    /// A low gripper moving through objects pushes them along, and knocks tall ones over.
    fn push_contacts(&mut self, before: [f64; 6], scene: &Scene) {
        let g = [self.eef[0], self.eef[1]];
        let motion = [g[0] - before[0], g[1] - before[1]];
        let speed = motion[0].hypot(motion[1]);
        if speed < 1e-4 {
            return;
        }
        let held = match self.held {
            Held::Object { index, .. } => Some(index),
            _ => None,
        };
        for i in 0..self.objects.len() {
            if Some(i) == held {
                continue;
            }
            let o = &self.objects[i];
            if self.eef[2] > o.top() - 0.005
                || o.inside
                    .is_some_and(|f| scene.fixtures[f].kind.is_container())
            {
                continue;
            }
            let reach = o.radius() + 0.018;
            let d = dist(g, o.pos);
            if d >= reach {
                continue;
            }
            let base = o.kind.base();
            let tall = base.shape == Shape::Round && !o.lying && base.height > 0.05;
            let o = &mut self.objects[i];
            if tall && speed > 0.02 && self.eef[2] > o.z + base.height * 0.5 {
                o.lying = true;
                o.yaw = motion[1].atan2(motion[0]);
                o.pos = [
                    o.pos[0] + motion[0] / speed * 0.03,
                    o.pos[1] + motion[1] / speed * 0.03,
                ];
                continue;
            }
            let dir = if d > 1e-6 {
                [(o.pos[0] - g[0]) / d, (o.pos[1] - g[1]) / d]
            } else {
                [motion[0] / speed, motion[1] / speed]
            };
            let push = reach - d;
            o.pos = [
                o.pos[0] + dir[0] * push + motion[0] * 0.5,
                o.pos[1] + dir[1] * push + motion[1] * 0.5,
            ];
            o.pos[0] = o.pos[0].clamp(WORKSPACE[0], WORKSPACE[1]);
            o.pos[1] = o.pos[1].clamp(WORKSPACE[2], WORKSPACE[3]);
            if let Some(f) = o.inside
                && !scene.fixtures[f].contains(o.pos, 0.0)
            {
                o.inside = None;
                o.z = 0.0;
            }
        }
    }
}

/// Where stove knob `k` sits.
#[must_use]
pub fn knob_position(f: &Fixture, k: usize) -> [f64; 2] {
    [
        f.centre[0] + if k == 0 { -0.5 } else { 0.5 } * f.half[0],
        f.centre[1] - f.half[1] + 0.015,
    ]
}

fn fixture_floor(scene: &Scene, fixture: Option<usize>) -> f64 {
    match fixture.map(|f| scene.fixtures[f].kind) {
        Some(FixtureKind::Shelf) => 0.06,
        Some(FixtureKind::CuttingBoard | FixtureKind::Platter) => 0.012,
        Some(FixtureKind::Rack) => 0.02,
        _ => 0.0,
    }
}

/// A free spot on the open table.
pub fn random_free_spot(scene: &Scene, objects: &[Object], rng: &mut Rng) -> [f64; 2] {
    let mut best = [0.0, 0.45];
    for _ in 0..60 {
        let p = [
            rng.range(WORKSPACE[0] + 0.05, WORKSPACE[1] - 0.05),
            rng.range(WORKSPACE[2] + 0.08, WORKSPACE[3] - 0.1),
        ];
        let clear_fixtures = scene.fixtures.iter().all(|f| !f.contains(p, -0.04));
        let clear_objects = objects.iter().all(|o| dist(o.pos, p) > o.radius() + 0.07);
        if clear_fixtures && clear_objects {
            return p;
        }
        best = p;
    }
    best
}

/// Euclidean distance in the plane.
#[must_use]
pub fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_catalog_has_enough_variety() {
        assert!(object_kinds().len() >= 60, "{}", object_kinds().len());
        let scenes: Vec<Scene> = (0..SCENES).map(scene).collect();
        let ids: std::collections::HashSet<&str> = scenes.iter().map(|s| s.id.as_str()).collect();
        assert_eq!(ids.len(), SCENES);
        assert!(scenes.iter().all(|s| s.fixtures.len() >= 3));
    }

    #[test]
    fn grasp_carry_and_place_into_a_container() {
        let mut rng = Rng::new(3, 0);
        let mut world = World::random(1, &mut rng);
        let scene = world.scene();
        let sink = scene
            .fixtures
            .iter()
            .position(|f| f.kind == FixtureKind::Sink)
            .unwrap();
        let i = world
            .objects
            .iter()
            .position(|o| o.inside.is_none())
            .unwrap();
        world.eef[0] = world.objects[i].pos[0];
        world.eef[1] = world.objects[i].pos[1];
        world.eef[2] = world.objects[i].top() - 0.01;
        world.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], &scene);
        world.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], &scene);
        assert!(matches!(world.held, Held::Object { index, .. } if index == i));
        let target = scene.fixtures[sink].centre;
        for _ in 0..30 {
            let dx = (target[0] - world.eef[0]).clamp(-0.05, 0.05);
            let dy = (target[1] - world.eef[1]).clamp(-0.05, 0.05);
            world.step(&[dx, dy, 0.0, 0.0, 0.0, 0.0, 0.0], &scene);
        }
        world.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], &scene);
        world.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], &scene);
        assert_eq!(world.objects[i].inside, Some(sink));
    }
}
