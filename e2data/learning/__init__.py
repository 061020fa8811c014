"""Learning from a store: the torch data loader, the policy, training and closed-loop evaluation.

``dataset`` needs only numpy/opencv/torch; ``policy``/``train`` need torch and diffusers;
``rollout`` needs the Meta-world extra. Nothing is downloaded: the image encoder is trained from scratch
(or loaded from a local checkpoint) and the language embedding is a hashed bag of words.
"""
