//! The named object lists (ALGORITHM.md 8.3) and continual learning's task order (8.8).

/// The 10 distinct objects (ALGORITHM.md 8.3).
pub const DISTINCT_10: [&str; 10] = [
    "mug",
    "bowl",
    "potted_meat_can",
    "spoon",
    "strawberry",
    "mustard_bottle",
    "dice",
    "golf_ball",
    "c_lego_duplo",
    "banana",
];

/// The 10 similar objects (ALGORITHM.md 8.3).
pub const SIMILAR_10: [&str; 10] = [
    "mug",
    "e_cups",
    "knife",
    "fork",
    "spoon",
    "c_cups",
    "d_cups",
    "cracker_box",
    "sugar_box",
    "pudding_box",
];

/// The 77 objects in Monty's episode order (ALGORITHM.md 8.3).
pub const YCB_77: [&str; 77] = [
    "mug",
    "bowl",
    "potted_meat_can",
    "master_chef_can",
    "i_cups",
    "spoon",
    "b_cups",
    "pitcher_base",
    "knife",
    "b_marbles",
    "h_cups",
    "strawberry",
    "power_drill",
    "padlock",
    "golf_ball",
    "hammer",
    "softball",
    "orange",
    "c_lego_duplo",
    "c_toy_airplane",
    "b_lego_duplo",
    "banana",
    "nine_hole_peg_test",
    "tomato_soup_can",
    "baseball",
    "g_cups",
    "gelatin_box",
    "lemon",
    "plum",
    "racquetball",
    "plate",
    "pudding_box",
    "e_cups",
    "apple",
    "j_cups",
    "foam_brick",
    "large_marker",
    "peach",
    "phillips_screwdriver",
    "a_toy_airplane",
    "e_lego_duplo",
    "sugar_box",
    "a_colored_wood_blocks",
    "c_cups",
    "pear",
    "f_cups",
    "wood_block",
    "d_lego_duplo",
    "b_toy_airplane",
    "b_colored_wood_blocks",
    "g_lego_duplo",
    "a_lego_duplo",
    "mini_soccer_ball",
    "medium_clamp",
    "a_marbles",
    "extra_large_clamp",
    "d_cups",
    "e_toy_airplane",
    "adjustable_wrench",
    "rubiks_cube",
    "f_lego_duplo",
    "a_cups",
    "skillet_lid",
    "sponge",
    "tennis_ball",
    "spatula",
    "d_toy_airplane",
    "chain",
    "scissors",
    "mustard_bottle",
    "bleach_cleanser",
    "tuna_fish_can",
    "cracker_box",
    "fork",
    "large_clamp",
    "dice",
    "flat_screwdriver",
];

/// The objects in continual learning's task order (ALGORITHM.md 8.8): alphabetical.
pub fn task_order(objects: &[String]) -> Vec<String> {
    let mut order = objects.to_vec();
    order.sort();
    order
}

/// The tasks (0-based) after which a condition with `every` evaluates, of `tasks`:
/// every `every`-th counted from 1, and the last.
pub fn evaluated_tasks(tasks: usize, every: usize) -> Vec<usize> {
    let every = every.max(1);
    (0..tasks)
        .filter(|t| (t + 1) % every == 0 || t + 1 == tasks)
        .collect()
}

/// The objects of a named list: `distinct_10`, `similar_10` or `ycb_77`.
pub fn named_object_list(list: &str) -> Option<Vec<String>> {
    let names: &[&str] = match list {
        "distinct_10" => &DISTINCT_10,
        "similar_10" => &SIMILAR_10,
        "ycb_77" => &YCB_77,
        _ => return None,
    };
    Some(names.iter().map(|s| s.to_string()).collect())
}
