"""Quickstart: browse a generated dataset, then iterate collaborative detection batches.

python examples/quickstart.py DATAROOT
"""

import argparse

from torch.utils.data import DataLoader

from devkit.dataset import CoUAVs
from devkit.torch_dataset import CollabDetectionDataset, collate

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("dataroot")
args = parser.parse_args()

db = CoUAVs(args.dataroot)  # finds the version; the nuscenes-devkit object is db.nusc
flight = db.flights[0]
print(flight, "split:", db.split_of(flight.name))
sample = db.samples(flight.name)[0]
for agent in db.agents(sample):
    boxes = db.boxes(sample, frame="ego", agent=agent.uav)  # devkit Box objects, UAV body frame
    print(f"UAV {agent.uav}: {len(agent.cameras)} cameras, {len(boxes)} annotated vehicles")
    print(
        "  FRONT camera:",
        agent.cameras["FRONT"].image_path,
        agent.cameras["FRONT"].intrinsic.tolist(),
    )

loader = DataLoader(
    CollabDetectionDataset(args.dataroot, "train"), batch_size=2, num_workers=2, collate_fn=collate
)
for batch in loader:
    print({k: tuple(v.shape) for k, v in batch.items() if hasattr(v, "shape")})
    break
