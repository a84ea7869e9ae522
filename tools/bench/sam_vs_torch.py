#!/usr/bin/env python3
"""Reference side of tools/bench/sam_vs_torch.sh: segment-anything ViT-L with
random weights (seeded), CPU, 2 threads. `python sam_vs_torch.py WEIGHTS MODE`,
MODE in make-weights, encoder, decoder, amgN, amgallN (N points per side), embed
(`... WEIGHTS embed EMB`: save the test image's embedding) and decN, decallN (the
generator on that embedding, `... WEIGHTS decN EMB`), decparity (`... WEIGHTS
decparity EMB OUT`: 64 prompts' decoder outputs); prints one JSON line."""
import json
import sys
import time

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from segment_anything import SamAutomaticMaskGenerator, SamPredictor, sam_model_registry

torch.set_num_threads(2)


def image():
    y, x = np.mgrid[0:480, 0:640]
    return np.stack([(x * 7 + y * 3) % 256, (x * y) % 256, ((x ^ y) * 5) % 256], -1).astype(np.uint8)


def main():
    path, mode = sys.argv[1], sys.argv[2]
    if mode == "make-weights":
        torch.manual_seed(0)
        sam = sam_model_registry["vit_l"]()
        sd = {k: v.contiguous() for k, v in sam.state_dict().items() if k not in ("pixel_mean", "pixel_std")}
        save_file(sd, path)
        return
    sam = sam_model_registry["vit_l"]()
    sam.load_state_dict(load_file(path), strict=False)
    sam.eval()
    img = image()
    with torch.no_grad():
        if mode == "encoder":
            x = torch.full((1, 3, 1024, 1024), 0.5)
            t = time.time()
            sam.image_encoder(x)
            out = {"seconds": time.time() - t}
        elif mode == "decoder":
            pred = SamPredictor(sam)
            pred.set_image(img)
            pts = np.array([[(i % 8) * 80.0 + 40.0, (i // 8) * 60.0 + 30.0] for i in range(64)])
            tp = torch.as_tensor(pred.transform.apply_coords(pts, pred.original_size))
            t = time.time()
            pred.predict_torch(tp[:, None, :], torch.ones(64, 1, dtype=torch.int), multimask_output=True, return_logits=True)
            out = {"seconds": time.time() - t, "prompts": 64}
        elif mode == "embed":  # save the test image's embedding for the decN modes
            pred = SamPredictor(sam)
            pred.set_image(img)
            save_file({"embedding": pred.get_image_embedding().contiguous()}, sys.argv[3])
            out = {"saved": sys.argv[3]}
        elif mode == "decparity":  # 64 prompts' decoder outputs on the saved embedding
            pred = SamPredictor(sam)
            pred.original_size, pred.input_size = img.shape[:2], (768, 1024)
            pred.features, pred.is_image_set = load_file(sys.argv[3])["embedding"], True
            pts = np.array([[(i % 8) * 80.0 + 40.0, (i // 8) * 60.0 + 30.0] for i in range(64)])
            tp = torch.as_tensor(pred.transform.apply_coords(pts, pred.original_size))
            _, iou, low = pred.predict_torch(tp[:, None, :], torch.ones(64, 1, dtype=torch.int), multimask_output=True, return_logits=True)
            save_file({"iou": iou.contiguous(), "low": low.contiguous()}, sys.argv[4])
            out = {"saved": sys.argv[4]}
        elif mode.startswith("dec"):  # the generator on the saved embedding: decoding only
            n = int(mode[6:]) if mode.startswith("decall") else int(mode[3:])
            kw = {"pred_iou_thresh": 0.0} if mode.startswith("decall") else {}
            gen = SamAutomaticMaskGenerator(sam, points_per_side=n, **kw)
            feats = load_file(sys.argv[3])["embedding"]
            p = gen.predictor

            def cached_set_image(image, image_format="RGB"):
                p.reset_image()
                p.original_size = image.shape[:2]
                p.input_size = tuple(p.transform.apply_image(image).shape[:2])
                p.features = feats
                p.is_image_set = True

            p.set_image = cached_set_image
            t = time.time()
            masks = gen.generate(img)
            out = {"decode_seconds": time.time() - t, "masks": len(masks)}
        else:
            if mode.startswith("amgall"):  # pred_iou_thresh 0: every mask is scored
                gen = SamAutomaticMaskGenerator(sam, points_per_side=int(mode[6:]), pred_iou_thresh=0.0)
            else:
                gen = SamAutomaticMaskGenerator(sam, points_per_side=int(mode[3:]))
            enc = [0.0]
            set_image = gen.predictor.set_image

            def timed_set_image(*a, **k):
                t0 = time.time()
                set_image(*a, **k)
                enc[0] += time.time() - t0

            gen.predictor.set_image = timed_set_image
            t = time.time()
            masks = gen.generate(img)
            total = time.time() - t
            out = {"seconds": total, "encoder_seconds": enc[0], "decode_seconds": total - enc[0], "masks": len(masks)}
    out["mode"] = mode
    print(json.dumps(out))


if __name__ == "__main__":
    main()
