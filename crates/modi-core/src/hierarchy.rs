//! Skeleton hierarchy of MoDi: pooling levels and neighbour lists computed from a skeleton's parents and feet.
//!
//! This is the algorithm of the official `StaticData.calculate_all_pooling_levels` and
//! `traits.neighbors_by_distance` (spec §1.4–1.5), including the global-position entity and one foot-contact
//! entity per foot at every level. `python/modi_py/hierarchy.py` implements the same algorithm; a test checks both give
//! identical lists. Entities of a level are ordered: skeletal entities (entity `i` is the edge whose child joint is
//! `i`, entity 0 the root pseudo-edge), then the global-position entity, then the contacts.

use serde::{Deserialize, Serialize};

/// The topology of one level (no channel or frame counts).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LevelTopology {
    /// Total entity count J = skeletal + 1 + contacts.
    pub entities: usize,
    /// Parent of each skeletal entity (entity 0 = root, parent −1).
    pub skeletal_parents: Vec<i32>,
    /// Index of the global-position (root velocity) entity, == `skeletal_parents.len()`.
    pub global_position_entity: usize,
    /// Contact entities, one per foot entity, in the order of `foot_entities`.
    pub contact_entities: Vec<usize>,
    /// Skeletal entities that carry a foot at this level.
    pub foot_entities: Vec<usize>,
    /// Distance-1 neighbour list of every entity, self first.
    pub neighbours: Vec<Vec<usize>>,
    /// For levels > 0: for each entity of the next coarser level, its entities at this level.
    pub pool: Option<Vec<Vec<usize>>>,
}

/// Errors of [`build_hierarchy`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum HierarchyError {
    #[error("skeleton parents must start with the root (-1) and list each parent before its child; joint {joint} has parent {parent}")]
    BadParents { joint: usize, parent: i32 },
    #[error("foot joint index {0} is out of range or is the root")]
    BadFoot(usize),
    #[error("skeleton needs at least 3 joints, found {0}")]
    TooSmall(usize),
    #[error("foot joint indices must be distinct and ascending (contact k belongs to the k-th smallest foot, as in the official code), found {0:?}")]
    UnsortedFeet(Vec<usize>),
}

/// One level of skeletal pooling: coarse parents and, for each coarse skeletal entity, its fine skeletal entities.
fn pool_once(parents: &[i32]) -> (Vec<i32>, Vec<Vec<usize>>) {
    let n = parents.len();
    let mut children = vec![Vec::new(); n];
    for (j, &p) in parents.iter().enumerate().skip(1) {
        children[p as usize].push(j);
    }
    let degree: Vec<usize> = children.iter().map(Vec::len).collect();
    // Coarse edges as (parent joint, child joint, fine edges), fine edges identified by their child joint.
    let mut coarse: Vec<(i32, usize, Vec<usize>)> = Vec::new();
    if degree.contains(&1) {
        // Maximal chains, DFS from the root visiting children in index order.
        let mut sequences: Vec<Vec<usize>> = Vec::new();
        let mut stack = vec![0usize];
        while let Some(start) = stack.pop() {
            for &c in children[start].iter() {
                let mut seq = vec![c];
                let mut cur = c;
                while degree[cur] == 1 {
                    cur = children[cur][0];
                    seq.push(cur);
                }
                if degree[cur] > 1 {
                    stack.push(cur);
                }
                sequences.push(seq);
            }
        }
        for seq in sequences {
            let mut groups: Vec<Vec<usize>> = seq.chunks(2).map(<[usize]>::to_vec).collect();
            if groups.len() > 1 && groups.last().is_some_and(|g| g.len() == 1) {
                let last = groups.pop().expect("non-empty");
                groups.last_mut().expect("non-empty").extend(last);
            }
            for g in groups {
                let first = g[0];
                let last = *g.last().expect("non-empty group");
                coarse.push((parents[first], last, g));
            }
        }
    } else {
        for (j, ch) in children.iter().enumerate() {
            if !ch.is_empty() {
                coarse.push((j as i32, ch[0], ch.clone()));
            }
        }
    }
    coarse.push((-1, 0, vec![0]));
    coarse.sort_by_key(|c| c.1);
    let mut new_id = vec![usize::MAX; n];
    for (k, c) in coarse.iter().enumerate() {
        new_id[c.1] = k;
    }
    let coarse_parents = coarse.iter().map(|c| if c.0 < 0 { -1 } else { new_id[c.0 as usize] as i32 }).collect();
    let pool = coarse.into_iter().map(|c| c.2).collect();
    (coarse_parents, pool)
}

/// Distance-1 neighbour lists with the global-position and contact entities (spec §1.5).
fn neighbour_lists(parents: &[i32], feet: &[usize]) -> Vec<Vec<usize>> {
    let n = parents.len();
    let glob = n;
    let mut lists: Vec<Vec<usize>> = (0..n)
        .map(|j| {
            let mut l = vec![j];
            if parents[j] >= 0 {
                l.push(parents[j] as usize);
            }
            l.extend((0..n).filter(|&c| parents[c] == j as i32));
            l
        })
        .collect();
    let root_list = lists[0].clone();
    let mut glob_list = vec![glob];
    glob_list.extend(root_list.iter().copied());
    for &r in &root_list {
        lists[r].push(glob);
    }
    lists.push(glob_list);
    for (k, &f) in feet.iter().enumerate() {
        let contact = glob + 1 + k;
        lists.push(vec![contact, f]);
        lists[f].push(contact);
    }
    lists
}

/// Builds all levels, coarse → fine, from the finest skeleton's `parents` and `feet` (joint indices).
///
/// Pooling repeats while a level has more than 2 skeletal entities, as in the official code
/// (Jasper: entity counts 4/5/10/12/23 including the extra entities).
pub fn build_hierarchy(parents: &[i32], feet: &[usize]) -> Result<Vec<LevelTopology>, HierarchyError> {
    if parents.len() < 3 {
        return Err(HierarchyError::TooSmall(parents.len()));
    }
    for (j, &p) in parents.iter().enumerate() {
        let ok = if j == 0 { p == -1 } else { p >= 0 && (p as usize) < j };
        if !ok {
            return Err(HierarchyError::BadParents { joint: j, parent: p });
        }
    }
    if let Some(&f) = feet.iter().find(|&&f| f == 0 || f >= parents.len()) {
        return Err(HierarchyError::BadFoot(f));
    }
    if feet.windows(2).any(|w| w[0] >= w[1]) {
        return Err(HierarchyError::UnsortedFeet(feet.to_vec()));
    }
    // Fine to coarse: (parents, feet, skeletal pool map into the finer level).
    type Skeleton = (Vec<i32>, Vec<usize>, Option<Vec<Vec<usize>>>);
    let mut skel: Vec<Skeleton> = vec![(parents.to_vec(), feet.to_vec(), None)];
    while skel.last().expect("non-empty").0.len() > 2 {
        let (fine_parents, fine_feet, _) = skel.last().expect("non-empty");
        let (coarse_parents, pool) = pool_once(fine_parents);
        let mut coarse_feet = Vec::new();
        for f in fine_feet {
            if let Some(c) = pool.iter().position(|g| g.contains(f))
                && !coarse_feet.contains(&c)
            {
                coarse_feet.push(c);
            }
        }
        // ascending, as the official `StaticData.foot_indexes` (and python/modi_py/hierarchy.py): pooling can put a
        // later fine foot into an earlier coarse entity
        coarse_feet.sort_unstable();
        let last = skel.len() - 1;
        skel[last].2 = Some(pool);
        skel.push((coarse_parents, coarse_feet, None));
    }
    // skel[k].2 now maps level k+1 (coarser) entities to level k (finer) entities; build fine → coarse records.
    let mut levels: Vec<LevelTopology> = Vec::with_capacity(skel.len());
    for (p, f, _) in skel.iter() {
        let n = p.len();
        let entities = n + 1 + f.len();
        levels.push(LevelTopology {
            entities,
            skeletal_parents: p.clone(),
            global_position_entity: n,
            contact_entities: (0..f.len()).map(|i| n + 1 + i).collect(),
            foot_entities: f.clone(),
            neighbours: neighbour_lists(p, f),
            pool: None,
        });
    }
    // Full pool maps (with extra entities) stored on the finer level: coarse entity -> finer entities.
    for k in 0..levels.len() - 1 {
        let skeletal_pool = skel[k].2.as_ref().expect("pooled level").clone();
        let coarse = &levels[k + 1];
        let fine = &levels[k];
        let mut pool = skeletal_pool;
        pool.push(vec![fine.global_position_entity]);
        for (i, _) in coarse.contact_entities.iter().enumerate() {
            pool.push(vec![fine.contact_entities[i]]);
        }
        levels[k].pool = Some(pool);
    }
    levels.reverse();
    Ok(levels)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Jasper parents and feet (spec §1.3).
    pub const JASPER: [i32; 20] = [-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 0, 14, 15, 0, 17, 18];

    #[test]
    fn feet_stay_ascending_at_every_level() {
        // expected: python/modi_py/hierarchy.py (coarse -> fine), which follows the official ascending
        // `foot_indexes`; fine feet [1, 2] of the first skeleton once came out as [2, 1] one level up
        type Case<'a> = (&'a [i32], &'a [usize], &'a [&'a [usize]]);
        let cases: [Case; 2] =
            [(&[-1, 0, 0, 2, 1], &[1, 2], &[&[1], &[1, 2], &[1, 2]]), (&[-1, 0, 1, 0, 3, 0, 5, 2], &[2, 4, 6], &[&[1], &[1, 2, 3], &[2, 4, 6]])];
        for (parents, feet, want) in cases {
            let got: Vec<Vec<usize>> = build_hierarchy(parents, feet).unwrap().into_iter().map(|l| l.foot_entities).collect();
            assert_eq!(got, want.iter().map(|w| w.to_vec()).collect::<Vec<_>>(), "{parents:?} feet {feet:?}");
        }
        assert!(matches!(build_hierarchy(&[-1, 0, 1, 0, 3], &[4, 2]), Err(HierarchyError::UnsortedFeet(_))));
        assert!(matches!(build_hierarchy(&[-1, 0, 1, 0, 3], &[2, 2]), Err(HierarchyError::UnsortedFeet(_))));
    }

    #[test]
    fn jasper_matches_the_verified_table() {
        let levels = build_hierarchy(&JASPER, &[16, 19]).unwrap();
        let counts: Vec<usize> = levels.iter().map(|l| l.entities).collect();
        assert_eq!(counts, [4, 5, 10, 12, 23]);
        assert_eq!(levels[0].skeletal_parents, [-1, 0]);
        assert_eq!(levels[1].skeletal_parents, [-1, 0, 1]);
        assert_eq!(levels[2].skeletal_parents, [-1, 0, 1, 1, 1, 0, 0]);
        assert_eq!(levels[3].skeletal_parents, [-1, 0, 1, 1, 3, 1, 5, 0, 0]);
        let v = |x: &[&[usize]]| x.iter().map(|s| s.to_vec()).collect::<Vec<_>>();
        assert_eq!(levels[1].pool.as_ref().unwrap(), &v(&[&[0], &[1, 2], &[3], &[4]]));
        assert_eq!(levels[2].pool.as_ref().unwrap(), &v(&[&[0], &[1, 5, 6], &[2, 3, 4], &[7], &[8]]));
        assert_eq!(levels[3].pool.as_ref().unwrap(), &v(&[&[0], &[1], &[2], &[3, 4], &[5, 6], &[7], &[8], &[9], &[10], &[11]]));
        assert_eq!(
            levels[4].pool.as_ref().unwrap(),
            &v(&[&[0], &[1, 2, 3], &[4, 5], &[6, 7], &[8, 9], &[10, 11], &[12, 13], &[14, 15, 16], &[17, 18, 19], &[20], &[21], &[22]])
        );
        let feet: Vec<Vec<usize>> = levels.iter().map(|l| l.foot_entities.clone()).collect();
        assert_eq!(feet, v(&[&[1], &[1], &[5, 6], &[7, 8], &[16, 19]]));
        assert_eq!(levels[0].neighbours, v(&[&[0, 1, 2], &[1, 0, 2, 3], &[2, 0, 1], &[3, 1]]));
        let n4 = &levels[4].neighbours;
        assert_eq!(n4[0], [0, 1, 14, 17, 20]);
        assert_eq!(n4[1], [1, 0, 2, 20]);
        assert_eq!(n4[3], [3, 2, 4, 6, 10]);
        assert_eq!(n4[5], [5, 4]);
        assert_eq!(n4[16], [16, 15, 21]);
        assert_eq!(n4[20], [20, 0, 1, 14, 17]);
        assert_eq!(n4[21], [21, 16]);
        assert_eq!(n4[22], [22, 19]);
    }

    #[test]
    fn rejects_bad_skeletons() {
        assert!(matches!(build_hierarchy(&[-1, 0, 5], &[]), Err(HierarchyError::BadParents { joint: 2, .. })));
        assert!(matches!(build_hierarchy(&[-1, 0, 1], &[7]), Err(HierarchyError::BadFoot(7))));
        assert!(matches!(build_hierarchy(&[-1, 0], &[]), Err(HierarchyError::TooSmall(2))));
    }
}
