"""Tiny random model folders in the published layouts of the input routes' models (issue 30).

* ``write_grounding_dino``: IDEA-Research/grounding-dino-tiny (config.json, model.safetensors,
  preprocessor_config.json, tokenizer.json, tokenizer_config.json, special_tokens_map.json, vocab.txt);
* ``write_sam``: facebook/sam-vit-base (config.json, model.safetensors, preprocessor_config.json).

Processor files are written in the hub's own JSON form (the installed transformers reads them back).
``steer=True`` sets a few output weights so that the random models give a known answer the route
tests can rely on: every Grounding DINO box spans the whole image side (width = height = 1 in the
model's normalised form, so each box holds the image centre) and SAM's mask logits are positive
everywhere (the mask is the whole padded box). Everything else stays random.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from transformers import (BertConfig, BertTokenizerFast, GroundingDinoConfig, GroundingDinoForObjectDetection,
                          SamConfig, SamMaskDecoderConfig, SamModel, SamPromptEncoderConfig, SamVisionConfig,
                          SwinConfig)

IMAGENET_MEAN, IMAGENET_STD = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]
VOCAB = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "shirt", "trousers", "hair", "clothing", "dress",
         "shoes", "hat", "suit", "socks", "a", "the", "red", "blue"]


def _json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2))


def write_grounding_dino(folder: Path, seed: int = 0, steer: bool = False) -> Path:
    """A tiny GroundingDinoForObjectDetection (Swin backbone, BERT text encoder) in grounding-dino-tiny's layout."""
    torch.manual_seed(seed)
    swin = SwinConfig(image_size=128, patch_size=4, embed_dim=16, depths=[1, 1, 1, 1], num_heads=[1, 1, 2, 2],
                      window_size=4, out_indices=[2, 3, 4], out_features=["stage2", "stage3", "stage4"])
    bert = BertConfig(vocab_size=len(VOCAB), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                      intermediate_size=37, max_position_embeddings=64)
    cfg = GroundingDinoConfig(backbone_config=swin, text_config=bert, num_queries=20, encoder_layers=1,
                              decoder_layers=2, encoder_ffn_dim=32, decoder_ffn_dim=32, encoder_attention_heads=2,
                              decoder_attention_heads=2, d_model=32, max_text_len=32, encoder_n_points=2,
                              decoder_n_points=2)
    model = GroundingDinoForObjectDetection(cfg)
    if steer:
        with torch.no_grad():
            for name, module in model.named_modules():
                if "bbox_embed" in name and name.endswith("layers.2"):
                    module.weight.zero_()
                    module.bias.copy_(torch.tensor([0.0, 0.0, 20.0, 20.0]))
    folder = Path(folder)
    model.save_pretrained(folder)
    (folder / "vocab.txt").write_text("\n".join(VOCAB) + "\n")
    BertTokenizerFast(vocab_file=str(folder / "vocab.txt"), do_lower_case=True, model_max_length=32).save_pretrained(
        folder)
    _json(folder / "special_tokens_map.json", {"cls_token": "[CLS]", "mask_token": "[MASK]", "pad_token": "[PAD]",
                                               "sep_token": "[SEP]", "unk_token": "[UNK]"})
    _json(folder / "preprocessor_config.json", {
        "do_normalize": True, "do_pad": True, "do_rescale": True, "do_resize": True, "format": "coco_detection",
        "image_mean": IMAGENET_MEAN, "image_processor_type": "GroundingDinoImageProcessor",
        "image_std": IMAGENET_STD, "processor_class": "GroundingDinoProcessor", "resample": 2,
        "rescale_factor": 0.00392156862745098, "size": {"longest_edge": 160, "shortest_edge": 128}})
    return folder


def write_sam(folder: Path, seed: int = 1, steer: bool = False) -> Path:
    """A tiny SamModel (ViT image encoder, prompt encoder, mask decoder) in sam-vit-base's layout."""
    torch.manual_seed(seed)
    cfg = SamConfig(
        vision_config=SamVisionConfig(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, image_size=64,
                                      patch_size=8, output_channels=16, mlp_dim=64, global_attn_indexes=[0],
                                      window_size=4, num_pos_feats=8),
        prompt_encoder_config=SamPromptEncoderConfig(hidden_size=16, image_size=64, patch_size=8,
                                                     mask_input_channels=4),
        mask_decoder_config=SamMaskDecoderConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                                                 mlp_dim=32, iou_head_hidden_dim=16))
    model = SamModel(cfg)
    if steer:
        with torch.no_grad():
            dec = model.mask_decoder
            dec.upscale_conv2.weight.zero_()
            dec.upscale_conv2.bias.fill_(1.0)
            for mlp in dec.output_hypernetworks_mlps:
                mlp.proj_out.weight.zero_()
                mlp.proj_out.bias.fill_(1.0)
    folder = Path(folder)
    model.save_pretrained(folder)
    _json(folder / "preprocessor_config.json", {
        "do_convert_rgb": True, "do_normalize": True, "do_pad": True, "do_rescale": True, "do_resize": True,
        "image_mean": IMAGENET_MEAN, "image_processor_type": "SamImageProcessor", "image_std": IMAGENET_STD,
        "pad_size": {"height": 64, "width": 64}, "processor_class": "SamProcessor", "resample": 2,
        "rescale_factor": 0.00392156862745098, "size": {"longest_edge": 64}})
    return folder


def write_grounded_sam(root: Path, steer: bool = False) -> tuple[Path, Path]:
    """Both folders under ``root`` (grounding-dino-tiny/, sam-vit-base/)."""
    return (write_grounding_dino(Path(root) / "grounding-dino-tiny", steer=steer),
            write_sam(Path(root) / "sam-vit-base", steer=steer))


def write_sdxl(root: Path, seed: int = 2) -> Path:
    """A tiny stable-diffusion-xl-base-1.0: unet/ (text_time additions), vae/, text_encoder/, text_encoder_2/
    (with projection), tokenizer/, tokenizer_2/, scheduler/ (Euler) and model_index.json."""
    from diffusers import AutoencoderKL, EulerDiscreteScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTextModelWithProjection

    from model_layouts import _tokenizer

    root = Path(root)
    torch.manual_seed(seed)
    UNet2DConditionModel(block_out_channels=(32, 64), layers_per_block=2, sample_size=32, in_channels=4,
                         out_channels=4, down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
                         up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"), attention_head_dim=(2, 4),
                         use_linear_projection=True, addition_embed_type="text_time", addition_time_embed_dim=8,
                         transformer_layers_per_block=(1, 2), projection_class_embeddings_input_dim=80,
                         cross_attention_dim=64).save_pretrained(root / "unet")
    AutoencoderKL(block_out_channels=[32, 64], in_channels=3, out_channels=3,
                  down_block_types=["DownEncoderBlock2D"] * 2, up_block_types=["UpDecoderBlock2D"] * 2,
                  latent_channels=4, sample_size=128).save_pretrained(root / "vae")
    EulerDiscreteScheduler(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
                           timestep_spacing="leading", steps_offset=1).save_pretrained(root / "scheduler")
    text = CLIPTextConfig(bos_token_id=0, eos_token_id=2, hidden_size=32, intermediate_size=37, num_attention_heads=4,
                          num_hidden_layers=2, pad_token_id=1, vocab_size=1000, projection_dim=32)
    CLIPTextModel(text).save_pretrained(root / "text_encoder")
    CLIPTextModelWithProjection(text).save_pretrained(root / "text_encoder_2")
    _tokenizer(root / "tokenizer")
    _tokenizer(root / "tokenizer_2")
    _json(root / "model_index.json", {
        "_class_name": "StableDiffusionXLPipeline", "_diffusers_version": "0.19.0.dev0",
        "force_zeros_for_empty_prompt": True, "add_watermarker": None,
        "scheduler": ["diffusers", "EulerDiscreteScheduler"], "text_encoder": ["transformers", "CLIPTextModel"],
        "text_encoder_2": ["transformers", "CLIPTextModelWithProjection"],
        "tokenizer": ["transformers", "CLIPTokenizer"], "tokenizer_2": ["transformers", "CLIPTokenizer"],
        "unet": ["diffusers", "UNet2DConditionModel"], "vae": ["diffusers", "AutoencoderKL"]})
    return root


def write_t2i_adapter(folder: Path, seed: int = 3) -> Path:
    """A tiny t2i-adapter-sketch-sdxl-1.0 (full_adapter_xl, 3 input channels): config.json + safetensors."""
    from diffusers import T2IAdapter

    torch.manual_seed(seed)
    T2IAdapter(in_channels=3, channels=[32, 64], num_res_blocks=2, downscale_factor=4,
               adapter_type="full_adapter_xl").save_pretrained(folder)
    return Path(folder)
