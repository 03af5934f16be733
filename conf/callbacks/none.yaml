# No optional callbacks (last.ckpt is still written).
{}
