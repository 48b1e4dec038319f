"""PyTorch reference architectures with torchvision's module names.

torchvision itself does not import beside torch 2.13 here, so AlexNet,
VGG16 and GoogLeNet are written out with exactly its layer layout and
state-dict keys (features.0.weight, inception3a.branch2.1.bn.running_var,
aux1.fc1.weight, ...): a real torchvision checkpoint loads into them, and
posejax.models.convert_torch converts their state dicts. They are also the
PyTorch side of benchmarks/train_step.py, where `pose_head` swaps the
ImageNet classifiers for the paper's fc_new (ReLU) + fc_out regressors.
"""

from __future__ import annotations

import torch
from torch import nn
import torch.nn.functional as F


def _pose_head(in_dim: int, head_dim: int, outputs: int) -> nn.Sequential:
  return nn.Sequential(nn.Linear(in_dim, head_dim), nn.ReLU(inplace=True),
                       nn.Linear(head_dim, outputs))


class _FeaturesClassifier(nn.Module):
  """torchvision's features -> avgpool -> classifier[:6] -> classifier[6]."""

  def pre_logits(self, x):
    x = torch.flatten(self.avgpool(self.features(x)), 1)
    return self.classifier[:6](x)

  def forward(self, x):
    return self.classifier[6](self.pre_logits(x))


class AlexNet(_FeaturesClassifier):

  def __init__(self, num_classes=1000, pose_head=None):
    super().__init__()
    self.features = nn.Sequential(
        nn.Conv2d(3, 64, 11, 4, 2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
        nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(inplace=True),
        nn.MaxPool2d(3, 2),
        nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(inplace=True),
        nn.Conv2d(384, 256, 3, padding=1), nn.ReLU(inplace=True),
        nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(inplace=True),
        nn.MaxPool2d(3, 2))
    self.avgpool = nn.AdaptiveAvgPool2d((6, 6))
    last = (nn.Linear(4096, num_classes) if pose_head is None else
            _pose_head(4096, *pose_head))
    self.classifier = nn.Sequential(
        nn.Dropout(0.5), nn.Linear(256 * 36, 4096), nn.ReLU(inplace=True),
        nn.Dropout(0.5), nn.Linear(4096, 4096), nn.ReLU(inplace=True), last)


class VGG16(_FeaturesClassifier):
  CFG = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M",
         512, 512, 512, "M")

  def __init__(self, num_classes=1000, pose_head=None):
    super().__init__()
    mods, c = [], 3
    for v in self.CFG:
      if v == "M":
        mods.append(nn.MaxPool2d(2, 2))
      else:
        mods += [nn.Conv2d(c, v, 3, padding=1), nn.ReLU(inplace=True)]
        c = v
    self.features = nn.Sequential(*mods)
    self.avgpool = nn.AdaptiveAvgPool2d((7, 7))
    last = (nn.Linear(4096, num_classes) if pose_head is None else
            _pose_head(4096, *pose_head))
    self.classifier = nn.Sequential(
        nn.Linear(512 * 49, 4096), nn.ReLU(True), nn.Dropout(0.5),
        nn.Linear(4096, 4096), nn.ReLU(True), nn.Dropout(0.5), last)


class BasicConv2d(nn.Module):

  def __init__(self, cin, cout, **kw):
    super().__init__()
    self.conv = nn.Conv2d(cin, cout, bias=False, **kw)
    self.bn = nn.BatchNorm2d(cout, eps=0.001)

  def forward(self, x):
    return F.relu(self.bn(self.conv(x)), inplace=True)


class Inception(nn.Module):

  def __init__(self, cin, c1, c3r, c3, c5r, c5, cp):
    super().__init__()
    self.branch1 = BasicConv2d(cin, c1, kernel_size=1)
    self.branch2 = nn.Sequential(BasicConv2d(cin, c3r, kernel_size=1),
                                 BasicConv2d(c3r, c3, kernel_size=3, padding=1))
    self.branch3 = nn.Sequential(BasicConv2d(cin, c5r, kernel_size=1),
                                 BasicConv2d(c5r, c5, kernel_size=3, padding=1))
    self.branch4 = nn.Sequential(
        nn.MaxPool2d(3, stride=1, padding=1, ceil_mode=True),
        BasicConv2d(cin, cp, kernel_size=1))

  def forward(self, x):
    return torch.cat([self.branch1(x), self.branch2(x), self.branch3(x),
                      self.branch4(x)], 1)


class InceptionAux(nn.Module):

  def __init__(self, cin, num_classes=1000, pose_head=None):
    super().__init__()
    self.conv = BasicConv2d(cin, 128, kernel_size=1)
    self.fc1 = nn.Linear(2048, 1024)
    self.fc2 = (nn.Linear(1024, num_classes) if pose_head is None else
                _pose_head(1024, *pose_head))
    self.dropout = nn.Dropout(0.7)

  def forward(self, x):
    x = self.conv(F.adaptive_avg_pool2d(x, (4, 4)))
    x = self.dropout(F.relu(self.fc1(torch.flatten(x, 1)), inplace=True))
    return self.fc2(x)


class GoogLeNet(nn.Module):
  """torchvision's GoogLeNet with transform_input=False, aux heads on."""

  def __init__(self, num_classes=1000, pose_head=None):
    super().__init__()
    self.conv1 = BasicConv2d(3, 64, kernel_size=7, stride=2, padding=3)
    self.maxpool1 = nn.MaxPool2d(3, stride=2, ceil_mode=True)
    self.conv2 = BasicConv2d(64, 64, kernel_size=1)
    self.conv3 = BasicConv2d(64, 192, kernel_size=3, padding=1)
    self.maxpool2 = nn.MaxPool2d(3, stride=2, ceil_mode=True)
    self.inception3a = Inception(192, 64, 96, 128, 16, 32, 32)
    self.inception3b = Inception(256, 128, 128, 192, 32, 96, 64)
    self.maxpool3 = nn.MaxPool2d(3, stride=2, ceil_mode=True)
    self.inception4a = Inception(480, 192, 96, 208, 16, 48, 64)
    self.inception4b = Inception(512, 160, 112, 224, 24, 64, 64)
    self.inception4c = Inception(512, 128, 128, 256, 24, 64, 64)
    self.inception4d = Inception(512, 112, 144, 288, 32, 64, 64)
    self.inception4e = Inception(528, 256, 160, 320, 32, 128, 128)
    self.maxpool4 = nn.MaxPool2d(2, stride=2, ceil_mode=True)
    self.inception5a = Inception(832, 256, 160, 320, 32, 128, 128)
    self.inception5b = Inception(832, 384, 192, 384, 48, 128, 128)
    self.aux1 = InceptionAux(512, num_classes, pose_head)
    self.aux2 = InceptionAux(528, num_classes, pose_head)
    self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
    self.dropout = nn.Dropout(0.2)
    self.fc = (nn.Linear(1024, num_classes) if pose_head is None else
               _pose_head(1024, *pose_head))

  def forward_all(self, x):
    """(logits, aux1, aux2, pre_logits)."""
    x = self.maxpool1(self.conv1(x))
    x = self.maxpool2(self.conv3(self.conv2(x)))
    x = self.maxpool3(self.inception3b(self.inception3a(x)))
    x = self.inception4a(x)
    a1 = self.aux1(x)
    x = self.inception4d(self.inception4c(self.inception4b(x)))
    a2 = self.aux2(x)
    x = self.maxpool4(self.inception4e(x))
    x = self.inception5b(self.inception5a(x))
    pre = torch.flatten(self.avgpool(x), 1)
    return self.fc(self.dropout(pre)), a1, a2, pre

  def pre_logits(self, x):
    return self.forward_all(x)[3]

  def forward(self, x):
    return self.forward_all(x)[0]


MODELS = {"alexnet": AlexNet, "vgg16": VGG16, "googlenet": GoogLeNet}
