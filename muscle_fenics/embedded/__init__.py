"""Models embedded in the grid: the embedding, the element machinery and its one term base,
fibers, springs, sheets, anchors, the ghost penalty, the attraction springs."""
