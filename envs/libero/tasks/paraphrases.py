"""Paraphrases of the 40 LIBERO instructions (facts C.1 `task.language`), for language robustness.

Each instruction has five paraphrases that name the same objects and the same goal. The first
three (`TRAIN`) are what SpinVLA's language augmentation draws from during training; the last two
(`HELD_OUT`) are kept for the `paraphrase` evaluation perturbation, so a policy is tested on
wordings it never saw.
"""

from __future__ import annotations

from envs.errors import ArvlaError

N_TRAIN = 3

_TABLE: dict[str, tuple[str, ...]] = {
    # ---- libero_spatial
    "pick up the black bowl between the plate and the ramekin and place it on the plate": (
        "grab the black bowl that sits between the plate and the ramekin and put it on the plate",
        "take the black bowl located between the ramekin and the plate and set it down on the plate",
        "lift the black bowl in between the plate and the ramekin, then put it onto the plate",
        "move the black bowl from the gap between the plate and the ramekin onto the plate",
        "put the black bowl that is between the ramekin and the plate on top of the plate",
    ),
    "pick up the black bowl next to the ramekin and place it on the plate": (
        "grab the black bowl beside the ramekin and put it on the plate",
        "take the black bowl that is by the ramekin and set it on the plate",
        "lift the black bowl near the ramekin and place it onto the plate",
        "move the black bowl sitting next to the ramekin onto the plate",
        "the black bowl beside the ramekin goes on the plate",
    ),
    "pick up the black bowl from table center and place it on the plate": (
        "grab the black bowl in the middle of the table and put it on the plate",
        "take the black bowl at the centre of the table and set it on the plate",
        "lift the black bowl from the middle of the table onto the plate",
        "move the bowl in the table's centre, the black one, onto the plate",
        "put the black bowl from the center of the table on the plate",
    ),
    "pick up the black bowl on the cookie box and place it on the plate": (
        "grab the black bowl sitting on the cookie box and put it on the plate",
        "take the black bowl off the cookie box and set it on the plate",
        "lift the black bowl from the top of the cookie box onto the plate",
        "move the black bowl resting on the box of cookies onto the plate",
        "put the black bowl that is on the cookie box on the plate",
    ),
    "pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate": (
        "grab the black bowl inside the wooden cabinet's top drawer and put it on the plate",
        "take the black bowl out of the top drawer of the wooden cabinet and set it on the plate",
        "lift the black bowl from the wooden cabinet's upper drawer onto the plate",
        "move the black bowl in the highest drawer of the wooden cabinet onto the plate",
        "put the black bowl from the top drawer of the wood cabinet on the plate",
    ),
    "pick up the black bowl on the ramekin and place it on the plate": (
        "grab the black bowl sitting on the ramekin and put it on the plate",
        "take the black bowl off the ramekin and set it on the plate",
        "lift the black bowl from on top of the ramekin onto the plate",
        "move the black bowl resting on the ramekin onto the plate",
        "put the black bowl that is on the ramekin on the plate",
    ),
    "pick up the black bowl next to the cookie box and place it on the plate": (
        "grab the black bowl beside the cookie box and put it on the plate",
        "take the black bowl that is by the cookie box and set it on the plate",
        "lift the black bowl near the cookie box and place it onto the plate",
        "move the black bowl sitting next to the box of cookies onto the plate",
        "the black bowl beside the cookie box goes on the plate",
    ),
    "pick up the black bowl on the stove and place it on the plate": (
        "grab the black bowl sitting on the stove and put it on the plate",
        "take the black bowl off the stove and set it on the plate",
        "lift the black bowl from the stove onto the plate",
        "move the black bowl resting on the stove top onto the plate",
        "put the black bowl that is on the stove on the plate",
    ),
    "pick up the black bowl next to the plate and place it on the plate": (
        "grab the black bowl beside the plate and put it on the plate",
        "take the black bowl that is by the plate and set it on the plate",
        "lift the black bowl near the plate and place it onto the plate",
        "move the black bowl sitting next to the plate onto it",
        "the black bowl beside the plate goes on the plate",
    ),
    "pick up the black bowl on the wooden cabinet and place it on the plate": (
        "grab the black bowl sitting on top of the wooden cabinet and put it on the plate",
        "take the black bowl off the wooden cabinet and set it on the plate",
        "lift the black bowl from the top of the wooden cabinet onto the plate",
        "move the black bowl resting on the wood cabinet onto the plate",
        "put the black bowl that is on the wooden cabinet on the plate",
    ),
    # ---- libero_object
    **{f"pick up the {item} and place it in the basket": (
        f"grab the {item} and put it in the basket",
        f"take the {item} and drop it into the basket",
        f"lift the {item} and set it inside the basket",
        f"move the {item} into the basket",
        f"put the {item} in the basket",
    ) for item in ("alphabet soup", "cream cheese", "salad dressing", "bbq sauce", "ketchup", "tomato sauce",
                   "butter", "milk", "chocolate pudding", "orange juice")},
    # ---- libero_goal
    "open the middle drawer of the cabinet": (
        "pull the cabinet's middle drawer open",
        "slide out the middle drawer of the cabinet",
        "open the cabinet's second drawer from the top",
        "pull out the middle drawer of the cabinet",
        "get the middle drawer of the cabinet open",
    ),
    "put the bowl on the stove": (
        "place the bowl on the stove",
        "set the bowl down on the stove",
        "move the bowl onto the stove",
        "put the bowl onto the cooktop",
        "the bowl goes on the stove",
    ),
    "put the wine bottle on top of the cabinet": (
        "place the wine bottle on the cabinet's top",
        "set the wine bottle down on top of the cabinet",
        "move the wine bottle onto the top of the cabinet",
        "put the bottle of wine on the cabinet",
        "stand the wine bottle on top of the cabinet",
    ),
    "open the top drawer and put the bowl inside": (
        "pull the top drawer open and place the bowl in it",
        "open the highest drawer and set the bowl inside",
        "slide out the top drawer, then put the bowl in it",
        "get the top drawer open and put the bowl into it",
        "open the upper drawer and place the bowl inside it",
    ),
    "put the bowl on top of the cabinet": (
        "place the bowl on the cabinet's top",
        "set the bowl down on top of the cabinet",
        "move the bowl onto the top of the cabinet",
        "put the bowl onto the cabinet",
        "the bowl goes on top of the cabinet",
    ),
    "push the plate to the front of the stove": (
        "slide the plate in front of the stove",
        "push the plate over to the front of the stove",
        "move the plate by pushing it to the stove's front",
        "shove the plate so it ends up in front of the stove",
        "push the plate until it is in front of the stove",
    ),
    "put the cream cheese in the bowl": (
        "place the cream cheese in the bowl",
        "drop the cream cheese into the bowl",
        "move the cream cheese into the bowl",
        "set the cream cheese inside the bowl",
        "the cream cheese goes in the bowl",
    ),
    "turn on the stove": (
        "switch the stove on",
        "turn the stove knob to on",
        "switch on the stove",
        "start the stove",
        "turn the stove's knob to switch it on",
    ),
    "put the bowl on the plate": (
        "place the bowl on the plate",
        "set the bowl down on the plate",
        "move the bowl onto the plate",
        "put the bowl onto the plate",
        "the bowl goes on the plate",
    ),
    "put the wine bottle on the rack": (
        "place the wine bottle on the rack",
        "set the wine bottle in the wine rack",
        "move the wine bottle onto the rack",
        "put the bottle of wine on the wine rack",
        "lay the wine bottle on the rack",
    ),
    # ---- libero_10
    "put both the alphabet soup and the tomato sauce in the basket": (
        "place the alphabet soup and the tomato sauce in the basket",
        "put the tomato sauce and the alphabet soup into the basket",
        "move both the alphabet soup and the tomato sauce into the basket",
        "drop the alphabet soup and the tomato sauce in the basket",
        "the alphabet soup and the tomato sauce both go in the basket",
    ),
    "put both the cream cheese box and the butter in the basket": (
        "place the cream cheese box and the butter in the basket",
        "put the butter and the cream cheese box into the basket",
        "move both the cream cheese box and the butter into the basket",
        "drop the box of cream cheese and the butter in the basket",
        "the cream cheese box and the butter both go in the basket",
    ),
    "turn on the stove and put the moka pot on it": (
        "switch the stove on and place the moka pot on it",
        "turn the stove on, then set the moka pot on top of it",
        "switch on the stove and put the moka pot onto it",
        "start the stove and move the moka pot onto it",
        "turn on the stove, then the moka pot goes on it",
    ),
    "put the black bowl in the bottom drawer of the cabinet and close it": (
        "place the black bowl in the cabinet's bottom drawer and shut it",
        "put the black bowl into the lowest drawer of the cabinet, then close the drawer",
        "move the black bowl into the bottom drawer of the cabinet and push it closed",
        "set the black bowl inside the cabinet's bottom drawer and close that drawer",
        "the black bowl goes in the bottom drawer of the cabinet, then close it",
    ),
    "put the white mug on the left plate and put the yellow and white mug on the right plate": (
        "place the white mug on the left plate and the yellow and white mug on the right plate",
        "put the white mug onto the left plate, then the yellow and white mug onto the right one",
        "set the white mug on the plate on the left and the yellow and white mug on the plate on the right",
        "move the white mug to the left plate and the yellow and white mug to the right plate",
        "the white mug goes on the left plate and the yellow and white mug on the right plate",
    ),
    "pick up the book and place it in the back compartment of the caddy": (
        "grab the book and put it in the caddy's back compartment",
        "take the book and set it in the rear compartment of the caddy",
        "lift the book and place it into the back section of the caddy",
        "move the book into the back compartment of the desk caddy",
        "put the book in the caddy's rear compartment",
    ),
    "put the white mug on the plate and put the chocolate pudding to the right of the plate": (
        "place the white mug on the plate and the chocolate pudding to the plate's right",
        "put the white mug onto the plate, then set the chocolate pudding right of the plate",
        "set the white mug on the plate and move the chocolate pudding to the right side of the plate",
        "move the white mug onto the plate and the chocolate pudding to the right of it",
        "the white mug goes on the plate and the chocolate pudding to its right",
    ),
    "put both the alphabet soup and the cream cheese box in the basket": (
        "place the alphabet soup and the cream cheese box in the basket",
        "put the cream cheese box and the alphabet soup into the basket",
        "move both the alphabet soup and the cream cheese box into the basket",
        "drop the alphabet soup and the box of cream cheese in the basket",
        "the alphabet soup and the cream cheese box both go in the basket",
    ),
    "put both moka pots on the stove": (
        "place the two moka pots on the stove",
        "put each of the moka pots onto the stove",
        "set both moka pots down on the stove",
        "move the two moka pots onto the stove",
        "both moka pots go on the stove",
    ),
    "put the yellow and white mug in the microwave and close it": (
        "place the yellow and white mug in the microwave and shut its door",
        "put the yellow and white mug into the microwave, then close the microwave",
        "set the yellow and white mug inside the microwave and close the door",
        "move the yellow and white mug into the microwave and close it",
        "the yellow and white mug goes in the microwave, then shut it",
    ),
}

TRAIN: dict[str, tuple[str, ...]] = {k: v[:N_TRAIN] for k, v in _TABLE.items()}
HELD_OUT: dict[str, tuple[str, ...]] = {k: v[N_TRAIN:] for k, v in _TABLE.items()}


def paraphrases_of(instruction: str, held_out: bool = True) -> tuple[str, ...]:
    """The held-out (default) or training paraphrases of a LIBERO instruction."""
    table = HELD_OUT if held_out else TRAIN
    if instruction not in table:
        known = "\n  ".join(sorted(table))
        raise ArvlaError(f"no paraphrases for instruction {instruction!r}; known instructions:\n  {known}")
    return table[instruction]
