from types import SimpleNamespace

from vln_bow.model import BagOfWords, tokenize


def test_unknown_words_map_to_unk_and_padding_is_masked():
    encoder = BagOfWords(["walk past the red sofa", "turn left"], embedding_size=4)
    features, mask = encoder(["walk to the zebra", "left"])
    assert features.shape == (2, 4, 4)
    assert mask.tolist() == [[True, True, True, True], [True, False, False, False]]
    assert encoder.vocab.get("zebra") is None
    assert tokenize("Turn LEFT, then 2 steps.") == ["turn", "left", "then", "2", "steps"]


def test_factory_builds_from_the_training_split():
    from vln_bow import BowConfig, _build

    episodes = [SimpleNamespace(instruction="go to the kitchen")]
    benchmark = SimpleNamespace(train_split="train", episodes=lambda split: episodes)
    encoder = _build(BowConfig(embedding_size=8), benchmark=benchmark)
    assert encoder.output_size == 8 and "kitchen" in encoder.vocab
