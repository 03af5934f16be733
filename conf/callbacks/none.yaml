# No optional callbacks (last.ckpt is still written, and the model's own validation callbacks stay: conf/model/*.yaml).
{}
