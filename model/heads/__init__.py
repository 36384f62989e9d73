"""The CenterNet detection head: decoding maps into boxes, and the detection loss beside it."""
