//! Object models: points in the model frame with a k-d tree over their locations
//! (ALGORITHM.md 3.2 to 3.6, 3.8).

use cmp_messages::flops::{self, Flops};
use cmp_messages::{PoseVectors, Rot3, Vec3};
use kiddo::SquaredEuclidean;

use crate::config::{GraphDeltaThresholds, LearnerConfig};
use crate::evidence::hue_difference;
use crate::neighbours::{NeighbourIndex, Neighbours, PointColumns, DEFAULT_CELL};
use crate::observation::FeatureObservation;

type Tree = kiddo::ImmutableKdTree<f64, 3>;

/// One object's learned point cloud in its model frame M, stored as structure of arrays
/// (3.6): inference touches one field of many points at a time.
#[derive(Debug, Clone)]
pub struct ObjectModel {
    id: String,
    locations: Vec<[f64; 3]>,
    normals: Vec<[f64; 3]>,
    dir1: Vec<[f64; 3]>,
    dir2: Vec<[f64; 3]>,
    pose_fully_defined: Vec<bool>,
    hsv: Vec<Option<[f64; 3]>>,
    principal_curvatures_log: Vec<Option<[f64; 2]>>,
    /// `p_first`: the object position of the first training episode (3.2).
    first_position: Vec3,
    /// `None` while the model is empty.
    tree: Option<Tree>,
    /// The radius-bounded neighbour index of the evidence update (4.3 step 3).
    neighbours: NeighbourIndex,
}

impl PartialEq for ObjectModel {
    fn eq(&self, other: &Self) -> bool {
        self.id == other.id
            && self.locations == other.locations
            && self.normals == other.normals
            && self.dir1 == other.dir1
            && self.dir2 == other.dir2
            && self.pose_fully_defined == other.pose_fully_defined
            && self.hsv == other.hsv
            && self.principal_curvatures_log == other.principal_curvatures_log
            && self.first_position == other.first_position
    }
}

/// ALGORITHM.md 3.2: a body-frame observation of an object placed at
/// `(body_from_model, position)` mapped into M:
/// `x_M = R^T (x_B - p_obj) + p_first`, `P_M = P_B R` (rows rotated by `R^T`).
pub fn observation_in_model(
    observation: &FeatureObservation,
    body_from_model: &Rot3,
    position: &Vec3,
    first_position: &Vec3,
) -> FeatureObservation {
    let model_from_body = body_from_model.inverse();
    FeatureObservation {
        location: model_from_body * (observation.location - position) + first_position,
        pose_vectors: observation.pose_vectors.rotated(&model_from_body),
        ..*observation
    }
}

impl ObjectModel {
    /// An empty model of `id` whose frame is anchored at `first_position` (3.2 `p_first`).
    pub fn new(id: impl Into<String>, first_position: Vec3) -> Self {
        Self {
            id: id.into(),
            locations: Vec::new(),
            normals: Vec::new(),
            dir1: Vec::new(),
            dir2: Vec::new(),
            pose_fully_defined: Vec::new(),
            hsv: Vec::new(),
            principal_curvatures_log: Vec::new(),
            first_position,
            tree: None,
            neighbours: NeighbourIndex::default(),
        }
    }

    /// A model holding exactly `points` (model frame), with no de-duplication: for
    /// loading and for synthetic models.
    pub fn from_points(
        id: impl Into<String>,
        first_position: Vec3,
        points: &[FeatureObservation],
    ) -> Self {
        let mut model = Self::new(id, first_position);
        for p in points {
            model.push(p);
        }
        model.rebuild_tree();
        model
    }

    /// The object id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// `p_first` of 3.2.
    pub fn first_position(&self) -> Vec3 {
        self.first_position
    }

    /// Number of stored points.
    pub fn len(&self) -> usize {
        self.locations.len()
    }

    /// True when the model has no points.
    pub fn is_empty(&self) -> bool {
        self.locations.is_empty()
    }

    /// Stored locations in M.
    pub fn locations(&self) -> &[[f64; 3]] {
        &self.locations
    }

    /// Stored normals in M.
    pub fn normals(&self) -> &[[f64; 3]] {
        &self.normals
    }

    /// Stored first curvature directions in M.
    pub fn dir1(&self) -> &[[f64; 3]] {
        &self.dir1
    }

    /// Stored pose_fully_defined flags.
    pub fn pose_fully_defined(&self) -> &[bool] {
        &self.pose_fully_defined
    }

    /// Stored hsv values.
    pub fn hsv(&self) -> &[Option<[f64; 3]>] {
        &self.hsv
    }

    /// Stored log curvatures.
    pub fn principal_curvatures_log(&self) -> &[Option<[f64; 2]>] {
        &self.principal_curvatures_log
    }

    /// Point `i` as an observation record in M.
    pub fn point(&self, i: usize) -> FeatureObservation {
        FeatureObservation {
            location: self.locations[i].into(),
            pose_vectors: PoseVectors::new(
                self.normals[i].into(),
                self.dir1[i].into(),
                self.dir2[i].into(),
            ),
            pose_fully_defined: self.pose_fully_defined[i],
            hsv: self.hsv[i],
            principal_curvatures_log: self.principal_curvatures_log[i],
        }
    }

    /// The pose-vector matrix `N_i` of point `i` (rows n, d1, d2).
    pub fn pose_matrix(&self, i: usize) -> cmp_messages::geometry::Mat3 {
        PoseVectors::new(
            self.normals[i].into(),
            self.dir1[i].into(),
            self.dir2[i].into(),
        )
        .as_matrix()
    }

    fn push(&mut self, p: &FeatureObservation) {
        self.locations.push(p.location.into());
        self.normals.push(p.pose_vectors.normal.into());
        self.dir1.push(p.pose_vectors.dir1.into());
        self.dir2.push(p.pose_vectors.dir2.into());
        self.pose_fully_defined.push(p.pose_fully_defined);
        self.hsv.push(p.hsv);
        self.principal_curvatures_log
            .push(p.principal_curvatures_log);
    }

    fn rebuild_tree(&mut self) {
        self.tree = (!self.locations.is_empty()).then(|| Tree::new_from_slice(&self.locations));
        self.neighbours = NeighbourIndex::new(
            PointColumns {
                locations: &self.locations,
                normals: &self.normals,
                dir1: &self.dir1,
                pose_fully_defined: &self.pose_fully_defined,
                hsv: &self.hsv,
                principal_curvatures_log: &self.principal_curvatures_log,
            },
            DEFAULT_CELL,
        );
    }

    /// The neighbour index of the evidence update.
    pub(crate) fn neighbour_index(&self) -> &NeighbourIndex {
        &self.neighbours
    }

    /// ALGORITHM.md 3.4/3.5: appends the model-frame `points` that are not redundant
    /// with an accepted point (old points first, never re-checked), in order, then
    /// rebuilds the k-d tree. Returns the number of points accepted. With `max_nodes_per_graph`,
    /// points past the cap are not accepted.
    pub fn extend(&mut self, points: &[FeatureObservation], config: &LearnerConfig) -> usize {
        self.extend_counted(points, config, None)
    }

    /// [`Self::extend`], adding its operations to `flops` when given (8.10): per point
    /// the grid key (3 divisions) and per candidate its squared distance (8), per
    /// candidate in range the feature tests (normal: a dot and arccos, 31; hue, 8; two
    /// curvature differences, 4), and per accepted point its key again (3); the search
    /// also by the k-d tree formula (one nearest point among those accepted so far).
    pub fn extend_counted(
        &mut self,
        points: &[FeatureObservation],
        config: &LearnerConfig,
        flops: Option<&mut Flops>,
    ) -> usize {
        let t = &config.graph_delta_thresholds;
        let counting = flops.is_some();
        let (mut queried, mut examined, mut compared, mut kd_tree, mut accepted) =
            (0u64, 0u64, 0u64, 0u64, 0u64);
        let before = self.len();
        // The tree over accepted points grows as points are accepted; a grid over the
        // distance threshold keeps the greedy scan near-linear.
        let mut grid = Grid::new(t.distance);
        for (i, loc) in self.locations.iter().enumerate() {
            grid.insert(loc, i);
        }
        for q in points {
            if config
                .max_nodes_per_graph
                .is_some_and(|cap| self.len() >= cap)
            {
                break;
            }
            let loc: [f64; 3] = q.location.into();
            queried += 1;
            if counting {
                kd_tree += flops::kd_tree_query(1, self.len() as u64, 1);
            }
            let mut redundant = false;
            for a in grid.near(&loc) {
                examined += 1;
                if distance_sq(&self.locations[a], &loc) < t.distance * t.distance {
                    compared += 1;
                    if self.is_redundant(a, q, t) {
                        redundant = true;
                        break;
                    }
                }
            }
            if !redundant {
                accepted += 1;
                grid.insert(&loc, self.len());
                self.push(q);
            }
        }
        if let Some(f) = flops {
            // Points past the cap are not looked at.
            f.learning += 3 * queried + (31 + 8 + 4) * compared + 3 * accepted;
            f.learning_search_grid += 8 * examined;
            f.learning_search_kd_tree += kd_tree;
        }
        self.rebuild_tree();
        self.len() - before
    }

    /// The feature criteria of 3.4 for accepted point `a` against new point `q`; a
    /// criterion counts only when its key is present.
    fn is_redundant(&self, a: usize, q: &FeatureObservation, t: &GraphDeltaThresholds) -> bool {
        let n_a = Vec3::from(self.normals[a]);
        let cos = n_a.dot(&q.pose_vectors.normal).clamp(-1.0, 1.0);
        if cos.acos() > t.normal_threshold_rad() {
            return false;
        }
        if let Some(h) = t.hsv {
            if let (Some(ha), Some(hq)) = (self.hsv[a], q.hsv) {
                if hue_difference(ha[0], hq[0]) > h[0] {
                    return false;
                }
            }
        }
        if let Some(c) = t.principal_curvatures_log {
            if let (Some(ca), Some(cq)) =
                (self.principal_curvatures_log[a], q.principal_curvatures_log)
            {
                if (ca[0] - cq[0]).abs() > c[0] || (ca[1] - cq[1]).abs() > c[1] {
                    return false;
                }
            }
        }
        true
    }

    /// The `k` nearest stored points of `query` (3.8), as (index, squared distance).
    /// Ties at equal distance come in any order.
    pub fn nearest(&self, query: &[f64; 3], k: usize) -> impl Iterator<Item = (usize, f64)> {
        let found = match (&self.tree, std::num::NonZeroUsize::new(k.min(self.len()))) {
            (Some(tree), Some(k)) => tree.nearest_n::<SquaredEuclidean>(query, k),
            _ => Vec::new(),
        };
        found.into_iter().map(|n| (n.item as usize, n.distance))
    }

    /// The `k` nearest stored points of `query` among those closer than `radius`
    /// (strict), as (index, squared distance), by ascending distance: the in-radius part
    /// of [`Self::nearest`]. Answered by the model's grid index (exactly the k-d tree's
    /// set; at equal distance the lower index comes first).
    pub fn nearest_within(
        &self,
        query: &[f64; 3],
        k: usize,
        radius: f64,
    ) -> impl Iterator<Item = (usize, f64)> {
        let mut found = Neighbours::default();
        self.neighbours
            .nearest_within(query, k.min(self.len()), radius, &mut found);
        let mut found: Vec<(usize, f64)> = found
            .iter()
            .map(|n| {
                (
                    self.neighbours.slot_index()[n.slot as usize] as usize,
                    n.distance_sq,
                )
            })
            .collect();
        found.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        found.into_iter()
    }

    /// [`Self::nearest_within`] answered by the k-d tree (the reference for the grid).
    pub fn nearest_within_kdtree(
        &self,
        query: &[f64; 3],
        k: usize,
        radius: f64,
    ) -> impl Iterator<Item = (usize, f64)> {
        let found = match (&self.tree, std::num::NonZeroUsize::new(k.min(self.len()))) {
            (Some(tree), Some(k)) => tree.nearest_n_within_exclusive::<SquaredEuclidean>(
                query,
                radius * radius,
                k,
                true,
                false,
            ),
            _ => Vec::new(),
        };
        found.into_iter().map(|n| (n.item as usize, n.distance))
    }
}

fn distance_sq(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// A uniform hash grid with cells of the de-duplication distance, used only while
/// learning: all accepted points within `distance` of a query lie in the 27 cells around it.
#[derive(Debug)]
struct Grid {
    cell: f64,
    cells: std::collections::HashMap<[i64; 3], Vec<usize>>,
}

impl Grid {
    fn new(distance: f64) -> Self {
        // A zero distance accepts everything; any positive cell size works then.
        Self {
            cell: if distance > 0.0 { distance } else { 1.0 },
            cells: Default::default(),
        }
    }

    fn key(&self, p: &[f64; 3]) -> [i64; 3] {
        p.map(|v| (v / self.cell).floor() as i64)
    }

    fn insert(&mut self, p: &[f64; 3], index: usize) {
        let key = self.key(p);
        self.cells.entry(key).or_default().push(index);
    }

    /// Candidates in the 27 neighbouring cells, in ascending index order (the greedy
    /// order of 3.4 does not matter for "exists", but determinism is cheap).
    fn near(&self, p: &[f64; 3]) -> impl Iterator<Item = usize> + '_ {
        let [x, y, z] = self.key(p);
        let mut found: Vec<usize> = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(v) = self.cells.get(&[x + dx, y + dy, z + dz]) {
                        found.extend_from_slice(v);
                    }
                }
            }
        }
        found.sort_unstable();
        found.into_iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn point(location: [f64; 3], normal: [f64; 3], hue: f64) -> FeatureObservation {
        let n = Vec3::from(normal).normalize();
        let d1 = n.cross(&Vec3::new(0.3, 0.5, 0.7)).normalize();
        FeatureObservation {
            location: location.into(),
            pose_vectors: PoseVectors::new(n, d1, n.cross(&d1)),
            pose_fully_defined: true,
            hsv: Some([hue, 0.5, 0.5]),
            principal_curvatures_log: Some([0.0, 0.0]),
        }
    }

    #[test]
    fn nearest_neighbours_equal_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        // Random cloud plus a planar patch with a shared coordinate (box-face data).
        let mut pts: Vec<FeatureObservation> = (0..1500)
            .map(|_| {
                point(
                    [
                        rng.gen_range(-0.05..0.05),
                        rng.gen_range(-0.05..0.05),
                        rng.gen_range(-0.05..0.05),
                    ],
                    [0.0, 0.0, 1.0],
                    0.1,
                )
            })
            .collect();
        pts.extend((0..500).map(|_| {
            point(
                [rng.gen_range(-0.05..0.05), rng.gen_range(-0.05..0.05), 0.05],
                [0.0, 0.0, 1.0],
                0.1,
            )
        }));
        let model = ObjectModel::from_points("cloud", Vec3::zeros(), &pts);
        let query = |rng: &mut ChaCha8Rng| [0, 1, 2].map(|_| rng.gen_range(-0.06..0.06));
        // Every stored point's squared distance to `q`, ascending.
        let brute_force = |q: &[f64; 3]| {
            let mut d: Vec<f64> = model
                .locations()
                .iter()
                .map(|p| distance_sq(p, q))
                .collect();
            d.sort_by(f64::total_cmp);
            d
        };
        for _ in 0..200 {
            let q = query(&mut rng);
            for k in [1, 10, 25] {
                let mut got: Vec<f64> = model.nearest(&q, k).map(|(_, d)| d).collect();
                got.sort_by(f64::total_cmp);
                let brute = brute_force(&q);
                assert_eq!(got.len(), k);
                // The same distances (so the same set up to ties), bit for bit.
                assert_eq!(got, brute[..k].to_vec());
                for (i, d) in model.nearest(&q, k) {
                    assert_eq!(distance_sq(&model.locations()[i], &q), d);
                }
            }
        }
        // The radius-bounded query is the in-radius part of the k nearest.
        for _ in 0..200 {
            let q = query(&mut rng);
            let r = 0.01;
            let mut got: Vec<f64> = model.nearest_within(&q, 10, r).map(|(_, d)| d).collect();
            got.sort_by(f64::total_cmp);
            let expected: Vec<f64> = brute_force(&q)
                .into_iter()
                .take(10)
                .filter(|d| *d < r * r)
                .collect();
            assert_eq!(got, expected);
        }
        // k larger than the model returns every point.
        let small = ObjectModel::from_points("small", Vec3::zeros(), &pts[..3]);
        assert_eq!(small.nearest(&[0.0; 3], 10).count(), 3);
    }

    /// The grid index gives exactly the k-d tree's radius-bounded k-NN: the same
    /// squared distances bit for bit, and the same points whenever the k-th distance is
    /// not tied; random clouds, a plane with a shared coordinate, duplicated points
    /// (ties), a sparse huge cloud (coarse cells) and queries outside the model.
    #[test]
    fn grid_neighbours_equal_the_kdtree() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let mut clouds: Vec<Vec<[f64; 3]>> = Vec::new();
        let cube = |rng: &mut ChaCha8Rng, n: usize, half: f64, c: [f64; 3]| -> Vec<[f64; 3]> {
            (0..n)
                .map(|_| c.map(|v| v + rng.gen_range(-half..half)))
                .collect()
        };
        clouds.push(cube(&mut rng, 2000, 0.05, [0.0, 1.5, 0.0]));
        let mut plane = cube(&mut rng, 800, 0.04, [0.0, 0.0, 0.0]);
        for p in plane.iter_mut().take(500) {
            p[2] = 0.02;
        }
        clouds.push(plane);
        let mut dup = cube(&mut rng, 300, 0.01, [0.1, -0.2, 0.3]);
        let copies: Vec<[f64; 3]> = dup.iter().take(150).copied().collect();
        dup.extend(copies);
        // A lattice: many exact ties.
        for i in 0..6 {
            for j in 0..6 {
                for k in 0..6 {
                    dup.push([
                        0.1 + i as f64 * 0.004,
                        -0.2 + j as f64 * 0.004,
                        0.3 + k as f64 * 0.004,
                    ]);
                }
            }
        }
        clouds.push(dup);
        clouds.push(cube(&mut rng, 500, 50.0, [0.0, 0.0, 0.0]));
        clouds.push(vec![[0.0, 0.0, 0.0]]);
        for cloud in &clouds {
            let pts: Vec<FeatureObservation> = cloud
                .iter()
                .map(|p| point(*p, [0.0, 0.0, 1.0], 0.1))
                .collect();
            let model = ObjectModel::from_points("cloud", Vec3::zeros(), &pts);
            let lo = cloud
                .iter()
                .fold([f64::INFINITY; 3], |a, p| [0, 1, 2].map(|i| a[i].min(p[i])));
            let hi = cloud.iter().fold([f64::NEG_INFINITY; 3], |a, p| {
                [0, 1, 2].map(|i| a[i].max(p[i]))
            });
            for q in 0..3000 {
                let query: [f64; 3] = if q % 3 == 0 {
                    // Near a stored point.
                    let p = cloud[rng.gen_range(0..cloud.len())];
                    p.map(|v| v + rng.gen_range(-0.008..0.008))
                } else if q % 7 == 0 {
                    // Exactly a stored point.
                    cloud[rng.gen_range(0..cloud.len())]
                } else {
                    [0, 1, 2].map(|i| rng.gen_range(lo[i] - 0.02..hi[i] + 0.02))
                };
                for (k, r) in [(10, 0.01 * (1.0 + 1e-9)), (1, 0.01), (3, 0.004), (25, 0.03)] {
                    let grid: Vec<(usize, f64)> = model.nearest_within(&query, k, r).collect();
                    let mut tree: Vec<(usize, f64)> =
                        model.nearest_within_kdtree(&query, k, r).collect();
                    let d = |v: &[(usize, f64)]| v.iter().map(|(_, d)| *d).collect::<Vec<_>>();
                    tree.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                    assert_eq!(d(&grid), d(&tree), "query {query:?} k {k} r {r}");
                    // Sorted by (distance, index), and the same points unless the last
                    // distance is tied.
                    assert!(grid.windows(2).all(|w| (w[0].1, w[0].0) < (w[1].1, w[1].0)));
                    let tied = grid.len() == k
                        && model
                            .locations()
                            .iter()
                            .filter(|p| distance_sq(p, &query) == grid[k - 1].1)
                            .count()
                            > 1;
                    if !tied {
                        let ids = |v: &[(usize, f64)]| {
                            let mut i: Vec<usize> = v.iter().map(|(i, _)| *i).collect();
                            i.sort_unstable();
                            i
                        };
                        assert_eq!(ids(&grid), ids(&tree));
                    }
                    for (i, d2) in &grid {
                        assert_eq!(distance_sq(&model.locations()[*i], &query), *d2);
                    }
                }
            }
        }
        // Empty models and non-finite queries give nothing.
        let empty = ObjectModel::new("empty", Vec3::zeros());
        assert_eq!(empty.nearest_within(&[0.0; 3], 10, 0.01).count(), 0);
        let model = ObjectModel::from_points(
            "one",
            Vec3::zeros(),
            &[point([0.0; 3], [0.0, 0.0, 1.0], 0.1)],
        );
        assert_eq!(
            model
                .nearest_within(&[f64::NAN, 0.0, 0.0], 10, 0.01)
                .count(),
            0
        );
        assert_eq!(model.nearest_within(&[0.0; 3], 10, 0.01).count(), 1);
    }

    #[test]
    fn dedup_follows_the_greedy_rule() {
        let config = LearnerConfig::default(); // 1 mm, normal pi/8, hue 0.1
        let mut model = ObjectModel::new("m", Vec3::zeros());
        let pts = [
            point([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.2),
            // 0.5 mm away, same features: redundant.
            point([0.0005, 0.0, 0.0], [0.0, 0.0, 1.0], 0.2),
            // 0.5 mm away but normal 30 deg off (> pi/8): kept.
            point([0.0, 0.0005, 0.0], [0.0, 0.5, 0.866], 0.2),
            // 0.5 mm away, hue 0.15 off: kept.
            point([0.0, 0.0, 0.0005], [0.0, 0.0, 1.0], 0.35),
            // Exactly 1 mm away: not near (strict <), kept.
            point([0.001, 0.0, 0.0], [0.0, 0.0, 1.0], 0.2),
        ];
        assert_eq!(model.extend(&pts, &config), 4);
        assert_eq!(model.len(), 4);
        // Extension: old points stay exactly; a redundant repeat adds nothing.
        let before = model.clone();
        assert_eq!(model.extend(&pts, &config), 0);
        assert_eq!(model, before);
        // The cap stops accepting points.
        let capped = LearnerConfig {
            max_nodes_per_graph: Some(2),
            ..LearnerConfig::default()
        };
        let mut m2 = ObjectModel::new("m2", Vec3::zeros());
        assert_eq!(m2.extend(&pts, &capped), 2);
    }

    #[test]
    fn supervised_transform_maps_into_the_model_frame() {
        let r = cmp_messages::geometry::from_euler_xyz_deg([30.0, 45.0, 60.0]);
        let p_obj = Vec3::new(0.0, 1.5, 0.0);
        let p_first = Vec3::new(0.1, 1.4, 0.0);
        let in_model = point([0.01, 0.02, 0.03], [0.0, 0.0, 1.0], 0.5);
        let in_body = FeatureObservation {
            location: r * (in_model.location - p_first) + p_obj,
            pose_vectors: in_model.pose_vectors.rotated(&r),
            ..in_model
        };
        let back = observation_in_model(&in_body, &r, &p_obj, &p_first);
        assert!((back.location - in_model.location).norm() < 1e-15);
        assert!((back.pose_vectors.as_matrix() - in_model.pose_vectors.as_matrix()).norm() < 1e-15);
    }
}
